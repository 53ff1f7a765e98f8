/*
 * ebike_real.h - the floating-point type of the firmware kit.
 *
 * float by default (one FPU instruction per operation on a Cortex-M4F);
 * build with -DEBIKE_USE_DOUBLE for double (hosts, reference runs).
 * Every libm call of the kit goes through the R_* macros below so that a
 * float build never promotes to double by accident.
 */
#ifndef EBIKE_REAL_H
#define EBIKE_REAL_H

#include <math.h>

#ifdef EBIKE_USE_DOUBLE
#define EBIKE_REAL double
#define EBIKE_C(x) x
#define R_EXP exp
#define R_EXPM1 expm1
#define R_COS cos
#define R_SIN sin
#define R_SQRT sqrt
#define R_ATAN2 atan2
#define R_RINT rint
#define R_FABS fabs
#define R_FLOOR floor
#else
#define EBIKE_REAL float
/* A literal of the build's type: EBIKE_C(0.5) is 0.5f in a float build. */
#define EBIKE_C(x) x##f
#define R_EXP expf
#define R_EXPM1 expm1f
#define R_COS cosf
#define R_SIN sinf
#define R_SQRT sqrtf
#define R_ATAN2 atan2f
#define R_RINT rintf
#define R_FABS fabsf
#define R_FLOOR floorf
#endif

typedef EBIKE_REAL ebike_real;

#endif /* EBIKE_REAL_H */
