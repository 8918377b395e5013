"""The experiment loop's compiled parts (above the kernels, below the experiment): torch's random
stream in C, and the ZL groups' move.

:class:`Stream` takes over a ``torch.Generator`` (CPU, MT19937) for the duration of a run: its
state is copied into C, the draws that the loop would make with torch (``draw_move_random``, the
Q controller's tie-break keys) are made there, draw for draw the same numbers in the same order
(zl_rng.h lists the transformations), and :meth:`Stream.sync` writes the state back, so that the
generator ends where the torch calls would have left it.  :func:`rng_exact` checks once per
process that the C draws equal torch's on this machine; where they do not (another torch, another
build of its kernels) the loop keeps drawing with torch.

:class:`ZLLoopGroup` is one ZL controller's agents in the loop: the state lives in tensors that the
kernel updates in place (only where the agent is active, as ``ZLController.learn`` keeps it), and
``act_groups`` runs consecutive groups in one call (draws, CS coding, us_if, move, responses).
:class:`QLoopGroup` is a Q controller's agents, for the parameter forms whose torch arithmetic the
C update reproduces (``QLoopGroup.supports``).  :class:`LoopCtx` holds the rest of the move for the
raycast arena's C kernel (``zl_loop_post``: step, wasted moves, counters, coverage cells, trial
ends written into the Records, route poses, restarts); ``zl_loop_run`` makes the moves up to the
next compaction in one call.  zltorch.experiment.simulate drives them (``compiled=None``) and keeps
the torch loop as the reference (``compiled=False``); tests/test_loop.py compares the two.
"""

from __future__ import annotations

import ctypes
from typing import Optional, Sequence

import numpy as np
import torch

from . import kernels
from .agents.qlearning import turns_punished as ql_turns_punished
from .network_move import kernel_int_args, packed_params, use_fused

__all__ = ["Stream", "rng_exact", "loop_available", "ZLLoopGroup", "GroupRun", "act_groups",
           "LoopCtx", "arena_supported", "QLoopGroup"]

_N = 624
_STATE_BYTES = _N * 4 + 16     # zl_mt: uint32 state[624], int64 left, next
_CHECK: dict = {}


def _lib():
    lib = kernels._load()
    if lib is None:
        return None
    if not getattr(lib, "_zl_loop_typed", False):
        vp, i64 = ctypes.c_void_p, ctypes.c_int64
        for name in ("zl_rng_rand_f32", "zl_rng_rand_f64", "zl_rng_randn_f32"):
            getattr(lib, name).argtypes = [vp, vp, i64]
            getattr(lib, name).restype = None
        lib.zl_rng_randint.argtypes = [vp, vp, i64, i64]
        lib.zl_rng_randint.restype = None
        lib.zl_loop_act.argtypes = [vp, i64, vp, vp, vp, vp, vp, vp]
        lib.zl_loop_act.restype = ctypes.c_int
        if lib.zl_rng_state_size() != _STATE_BYTES:
            raise OSError("zl_mt layout mismatch")
        lib.zl_loop_words_export.argtypes = [i64, i64, i64, i64]
        lib.zl_loop_words_export.restype = i64
        if lib.zl_loop_group_size() != 8 * _GROUP_LEN:
            raise OSError("zl_loop_group layout mismatch")
        lib._zl_loop_typed = True
    return lib


class Stream:
    """A CPU ``torch.Generator``'s MT19937 stream, drawn in C (see the module docstring).

    While a Stream is in use, nothing else may draw from its generator; :meth:`sync` (also at
    ``with`` exit) writes the state back."""

    def __init__(self, generator: torch.Generator):
        self.generator = generator
        self._template = generator.get_state().clone()
        raw = self._template.numpy()
        left = int(raw[8:12].view(np.int32)[0])
        nxt = int(raw[16:24].view(np.uint64)[0])
        state = raw[24:24 + 8 * _N].view(np.uint64)
        self.mem = np.zeros(_STATE_BYTES, dtype=np.uint8)
        self.mem[:4 * _N].view(np.uint32)[:] = state.astype(np.uint32)
        self.mem[4 * _N:].view(np.int64)[:] = (left, nxt)
        self.ptr = self.mem.ctypes.data
        self.lib = _lib()

    def sync(self) -> None:
        """Write the stream's state back into the generator."""
        st = self._template.clone()
        raw = st.numpy()
        left, nxt = self.mem[4 * _N:].view(np.int64)
        raw[8:12].view(np.int32)[0] = left
        raw[16:24].view(np.uint64)[0] = nxt
        raw[24:24 + 8 * _N].view(np.uint64)[:] = self.mem[:4 * _N].view(np.uint32)
        self.generator.set_state(st)

    def __enter__(self) -> "Stream":
        return self

    def __exit__(self, *exc) -> None:
        self.sync()

    # the torch calls reproduced (float32 unless said)
    def rand(self, *shape, dtype=torch.float32) -> torch.Tensor:
        out = torch.empty(shape, dtype=dtype)
        fn = self.lib.zl_rng_rand_f64 if dtype == torch.float64 else self.lib.zl_rng_rand_f32
        fn(self.ptr, out.data_ptr(), out.numel())
        return out

    def randn(self, *shape) -> torch.Tensor:
        out = torch.empty(shape, dtype=torch.float32)
        if out.numel() < 16:
            raise ValueError("Stream.randn: fewer than 16 values (torch draws those differently)")
        self.lib.zl_rng_randn_f32(self.ptr, out.data_ptr(), out.numel())
        return out

    def randint(self, high: int, *shape) -> torch.Tensor:
        out = torch.empty(shape, dtype=torch.long)
        self.lib.zl_rng_randint(self.ptr, out.data_ptr(), out.numel(), int(high))
        return out


def rng_exact() -> bool:
    """Whether the C stream gives torch's numbers here (checked once per process on a mix of the
    loop's draws, including randn sizes that are and are not multiples of 16)."""
    if "ok" in _CHECK:
        return _CHECK["ok"]
    ok = False
    try:
        if _lib() is not None and torch.get_default_dtype() == torch.float32:
            g1, g2 = torch.Generator().manual_seed(20240), torch.Generator().manual_seed(20240)
            s = Stream(g2)
            ok = True
            for n in (16, 180, 183, 3 * 60 * 37, 100003):
                ok &= torch.equal(torch.randn(n, generator=g1), s.randn(n))
                ok &= torch.equal(torch.randint(0, 3, (n // 3,), generator=g1),
                                  s.randint(3, n // 3))
                ok &= torch.equal(torch.rand(n // 7, generator=g1, dtype=torch.float64),
                                  s.rand(n // 7, dtype=torch.float64))
                ok &= torch.equal(torch.rand(n // 5, 3, generator=g1), s.rand(n // 5, 3))
                ok &= torch.equal(torch.rand(n, generator=g1) * 2 - 1, s.rand(n) * 2 - 1)
            s.sync()
            ok &= torch.equal(g1.get_state(), g2.get_state())
            ok &= torch.equal(torch.rand(5, generator=g1), torch.rand(5, generator=g2))
    except (OSError, AttributeError, RuntimeError, ValueError):
        ok = False
    _CHECK["ok"] = bool(ok)
    return _CHECK["ok"]


def loop_available() -> bool:
    """The compiled loop can run: the kernel is built and the C stream is exact."""
    return kernels.fused_available() and rng_exact()


# ------------------------------------------------------------------------------------------------
_GROUP_LEN = 39 + 11  # zl_args (39 x 8 bytes) + row0, gaussian, rr_trials, 6 pointers, trial_reset,
#                     turn_us
_GroupArray = ctypes.c_int64 * _GROUP_LEN


class ZLLoopGroup:
    """One ZL controller's agents in the loop (rows row0 .. row0+B-1 of the batch).

    ``state`` is the controller's ZLState; its tensors are made contiguous and then updated in
    place by every :func:`act_groups` call (keep using ``self.state``)."""

    def __init__(self, ctrl, state, row0: int):
        p = ctrl.params
        B = ctrl.n_agents
        f32 = torch.float32
        self.ctrl, self.row0, self.B = ctrl, int(row0), B
        self.state = state = type(state)(**{k: v.contiguous() for k, v in vars(state).items()})
        n_cs, n_r = state.n_cs, state.n_responses
        S = p.move_steps
        e = torch.empty
        self.scratch = (e((B, n_cs), dtype=f32), e((B, n_r), dtype=f32), e((S, B, n_r), dtype=f32),
                        e((S, B), dtype=torch.long), e(B, dtype=torch.bool),
                        e(B, dtype=torch.long))
        gaussian = p.noise_dist == "gaussian"
        N = S * B * n_r
        self.words = e(N + (16 if gaussian and N % 16 else 0) + S * B + 3 * B, dtype=torch.int32)
        if _lib().zl_loop_words_export(S, B, n_r, int(gaussian)) != self.words.numel():
            raise RuntimeError("ZLLoopGroup: word count mismatch with the kernel")
        self.response = e(B, dtype=torch.long)
        self.outs = (e(B, dtype=torch.long), e(B, dtype=torch.bool))    # response_step, us
        self.params_table = packed_params(p, B, f32)
        self.table = ctrl._table.to(f32).contiguous()
        self.row_off = None if ctrl._row_off is None else ctrl._row_off.contiguous()
        self.scale = ctrl._scale.to(f32).contiguous()
        self.us = ctrl._us.to(f32).contiguous()
        self.rrp = ctrl._rrp.contiguous()
        self.turn_us = None if ctrl._turn_us is None else ctrl._turn_us.to(f32).contiguous()
        st = state
        cs, usif, noise, pick, rm, rr = self.scratch
        ins = (self.params_table, st.t_cs, st.t_us, st.t_r, st.vx, st.w, st.r_active, st.r_left,
               cs, usif, noise, pick, rm, rr)
        outs = (st.t_cs, st.t_us, st.t_r, st.vx, st.w, st.r_active, st.r_left, self.response,
                self.outs[0], self.outs[1])
        self.args = _GroupArray(*kernel_int_args(p, B, n_cs, n_r, True),
                                *[t.data_ptr() for t in ins], *[t.data_ptr() for t in outs], 0,
                                self.row0, int(p.noise_dist == "gaussian"),
                                int(p.random_response_trials), self.table.data_ptr(),
                                0 if self.row_off is None else self.row_off.data_ptr(),
                                self.scale.data_ptr(), self.us.data_ptr(), self.rrp.data_ptr(),
                                self.words.data_ptr(), int(p.trace_reset == "trial"),
                                0 if self.turn_us is None else self.turn_us.data_ptr())

    @staticmethod
    def supports(ctrl, state) -> bool:
        """Whether this controller runs in the compiled loop (else: its torch path)."""
        from .agents.controllers import ZLController
        return type(ctrl) is ZLController and _no_grad_ok(ctrl, state)


def _no_grad_ok(ctrl, state) -> bool:
    return (ctrl.dtype == torch.float32 and state.t_us.dtype == torch.float32
            and state.n_responses == 3 and state.n_cs <= kernels.MAX_CS and ctrl.backend != "torch"
            and not state.w.requires_grad and not state.vx.requires_grad
            and not (torch.is_grad_enabled() and ctrl._params_grad)   # never drop a gradient
            and use_fused(ctrl.backend, state, ctrl.params, params_grad=ctrl._params_grad))


class GroupRun:
    """Consecutive ZL groups run by one C call (their argument blocks side by side)."""

    def __init__(self, groups: Sequence[ZLLoopGroup]):
        self.groups = list(groups)
        n = len(self.groups)
        self.block = (ctypes.c_int64 * (_GROUP_LEN * n))()
        for i, g in enumerate(self.groups):
            ctypes.memmove(ctypes.addressof(self.block) + 8 * _GROUP_LEN * i, g.args,
                           8 * _GROUP_LEN)
        self.ptr = ctypes.addressof(self.block)
        self.n = n


def act_groups(run: GroupRun, stream: Stream, sensors: torch.Tensor, outcomes: torch.Tensor,
               trial: torch.Tensor, active: Optional[torch.Tensor], actions: torch.Tensor) -> None:
    """One move of every group of ``run``: responses into ``actions`` (their rows), states in
    place.  sensors (Bc, 5) bool, outcomes (Bc, 3) bool, trial (Bc,) long, active (Bc,) bool or
    None (every agent active), actions (Bc,) long; all contiguous."""
    if sensors.dtype != torch.bool or outcomes.dtype != torch.bool:
        raise TypeError("act_groups: sensors and outcomes must be bool tensors")
    sensors, outcomes = sensors.contiguous(), outcomes.contiguous()
    if stream.lib.zl_loop_act(stream.ptr, run.n, run.ptr, sensors.data_ptr(), outcomes.data_ptr(),
                              trial.data_ptr(), None if active is None else active.data_ptr(),
                              actions.data_ptr()) != 0:
        raise RuntimeError("zl_loop_act rejected its arguments")


# ------------------------------------------------------------------------------------------------
# The rest of the move (zl_loop_post in zl_move.c)
_P = ctypes.c_void_p
_CTX_FIELDS = ([(n, ctypes.c_int64) for n in ("Bc", "T", "M", "route_last", "cover_side",
                                             "pass_outcomes")]
               + [(n, ctypes.c_double) for n in ("cell", "start_x", "start_y", "start_th")]
               + [(n, _P) for n in (
                   "geom", "arena_outcomes", "arena_step", "x", "y", "th", "dist", "nfwd",
                   "nmov", "nx", "ny", "nth", "ndist", "nnfwd", "nnmov", "step_actions",
                   "wasted", "sensors", "sensors2", "start_sensors", "outcomes", "collided",
                   "actions", "trial", "k", "gid", "active", "active_prev", "end", "visited",
                   "start_visited", "rec_success", "rec_moves", "rec_forward", "rec_cells",
                   "rec_distance", "is_route", "route_gid", "route_trial", "route_pose",
                   "layout", "starts")]
               + [(n, ctypes.c_int64) for n in ("n_active", "n_ends", "n_route", "bad",
                                                 "ends_total", "nthreads")])


class LoopCtx(ctypes.Structure):
    """Mirror of ``zl_loop_ctx`` in zl_move.c."""
    _fields_ = _CTX_FIELDS


def arena_supported(arena, state) -> bool:
    """Whether the whole move can run in C with this arena: the raycast arena's C kernel in
    float32 (its step takes the outcomes)."""
    from .arena.raycast import RaycastArena
    fast = getattr(arena, "_fast", None)
    return (isinstance(arena, RaycastArena) and fast is not None and arena.dtype == torch.float32
            and all(t.dtype == torch.float32 for t in (state.x, state.y, state.heading,
                                                      state.distance))
            and state.n_forward.dtype == torch.long and state.n_moves.dtype == torch.long)


def _typed_post(lib):
    if not getattr(lib, "_zl_post_typed", False):
        if lib.zl_loop_ctx_size() != ctypes.sizeof(LoopCtx):
            raise OSError("zl_loop_ctx layout mismatch")
        lib.zl_loop_outcomes.argtypes = [_P]
        lib.zl_loop_post.argtypes = [_P]
        lib.zl_loop_move.argtypes = [_P, ctypes.c_int64, _P, _P]
        lib.zl_loop_run.argtypes = [_P, ctypes.c_int64, _P, _P, ctypes.c_int64, ctypes.c_int64]
        lib.zl_loop_run.restype = ctypes.c_int64
        if lib.zl_q_group_size() != 8 * _Q_LEN:
            raise OSError("zl_q_group layout mismatch")
        for fn in (lib.zl_loop_outcomes, lib.zl_loop_post, lib.zl_loop_move):
            fn.restype = ctypes.c_int
        lib._zl_post_typed = True
    return lib


def fn_address(fn) -> int:
    """The address of a ctypes function (to be called from C)."""
    return ctypes.cast(fn, ctypes.c_void_p).value


# ------------------------------------------------------------------------------------------------
# Q-learning groups (zl_q_group in zl_move.c)
_Q_LEN = 18


def _q_number_ok(v, B: int) -> bool:
    if isinstance(v, torch.Tensor):
        return (v.dim() == 1 and v.shape[0] == B and v.dtype == torch.float64
                and not v.requires_grad and v.device.type == "cpu")
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class QLoopGroup:
    """One Q controller's agents in the compiled loop (rows row0 .. row0+B-1), its table updated
    in place (keep using ``self.state``)."""

    def __init__(self, ctrl, state, row0: int):
        p, B = ctrl.params, ctrl.n_agents
        self.ctrl, self.row0, self.B = ctrl, int(row0), B
        self.state = state = type(state)(q=state.q.contiguous(), n=state.n.contiguous())
        f32, f64 = torch.float32, torch.float64
        full = lambda v, dt: (v.to(dt).contiguous() if isinstance(v, torch.Tensor)    # noqa: E731
                              else torch.full((B,), float(v), dtype=dt))
        if ctrl._eps_schedule:
            eps_mode = 2 if isinstance(ctrl._eps, torch.Tensor) else 1
            self.eps_trials = full(ctrl._eps_trials, f64)
        else:
            e = p.epsilon
            eps_mode = 2 if isinstance(e, torch.Tensor) else (1 if e > 0.0 else 0)
            self.eps_trials = None
        self.eps = full(ctrl._eps if ctrl._eps_schedule else p.epsilon, f64)
        self.lr = full(p.lr_numerator, f32)
        self.gamma = full(p.gamma, f32)
        pun = p.punishment
        self.neg_pun = (-(pun.to(f32))).contiguous() if isinstance(pun, torch.Tensor) else \
            torch.full((B,), float(-pun), dtype=f32)
        self.obs_table = ctrl._obs_table.contiguous()
        tp = p.turn_punishment        # extension E1, or None (the paper)
        self.turn_pun = full(tp, f32) if ql_turns_punished(p) else None
        self.row_off = None if ctrl._row_off is None else ctrl._row_off.contiguous()
        self.obs, self.act = torch.empty(B, dtype=torch.long), torch.empty(B, dtype=torch.long)
        self.words = torch.empty(5 * B, dtype=torch.int32)
        ptr = lambda t: 0 if t is None else t.data_ptr()                         # noqa: E731
        self.args = (ctypes.c_int64 * _Q_LEN)(
            self.row0, B, state.n_states, eps_mode, int(isinstance(p.lr_numerator, torch.Tensor)),
            *[ptr(t) for t in (state.q, state.n, self.obs_table, self.row_off, self.eps,
                               self.eps_trials, self.lr, self.gamma, self.neg_pun, self.obs,
                               self.act, self.words, self.turn_pun)])
        self.ptr = ctypes.addressof(self.args)

    @staticmethod
    def supports(ctrl, state) -> bool:
        """Whether the C update reproduces this controller's torch arithmetic: lr_power 1 (the
        power is torch's vectorised pow), numbers as Python floats or float64 (B,) tensors."""
        from .agents.controllers import QController
        if type(ctrl) is not QController or ctrl.dtype != torch.float32:
            return False
        p, B = ctrl.params, ctrl.n_agents
        if isinstance(p.lr_power, torch.Tensor) or p.lr_power != 1.0:
            return False
        if not all(_q_number_ok(getattr(p, n), B) for n in
                   ("lr_numerator", "gamma", "punishment", "epsilon", "epsilon_trials",
                    "turn_punishment")):
            return False
        return (state.q.dtype == torch.float32 and state.n.dtype == torch.long
                and state.q.dim() == 3 and state.q.shape[2] == 3 and state.q.shape[0] == B)
