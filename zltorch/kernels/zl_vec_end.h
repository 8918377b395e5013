/* The end of one inclusion of zl_vec.h: its macros undefined, so that the next inclusion (another
 * element type or width) can define them anew. */
#undef SEL
#undef SELI
#undef LD
#undef LDI
#undef ST
#undef ZV
#undef ZM
#undef ZW
#undef ZLF
#undef ZL_CAT
#undef ZL_CAT2
#undef ZL_VEC_BYTES
