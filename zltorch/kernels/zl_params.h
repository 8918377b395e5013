/* Generated from zltorch.params.PARAMS by zltorch.params.kernel_header(); do not edit.
   Rows of the packed (ZP_COUNT, B) parameter table. */
#ifndef ZL_PARAMS_H
#define ZL_PARAMS_H
enum {
    ZP_BETA,
    ZP_EPSILON,
    ZP_XI,
    ZP_NU,
    ZP_SIGMA,
    ZP_MU,
    ZP_KAPPA,
    ZP_ETA_I,
    ZP_ETA_D,
    ZP_PSI,
    ZP_OMEGA,
    ZP_LAMBDA_POS,
    ZP_LAMBDA_NEG,
    ZP_V_US,
    ZP_EXPLORE_NOISE,
    ZP_VX_MAX,
    ZP_W_MAX,
    ZP_PHI,
    ZP_COUNT
};
#define ZL_PARAM_NAMES "beta epsilon xi nu sigma mu kappa eta_i eta_d psi omega lambda_pos lambda_neg v_us explore_noise vx_max w_max phi"
#endif
