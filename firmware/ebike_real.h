/*
 * ebike_real.h - the floating-point type of the firmware kit.
 *
 * float by default (one FPU instruction per operation on a Cortex-M4F);
 * build with -DEBIKE_USE_DOUBLE for double (hosts, reference runs).
 * The only libm functions the float build calls are sqrtf and fabsf (both
 * single instructions on an FPU, with -fno-math-errno); exp, expm1, sin, cos
 * and atan2 are the kit's own there (ebike_estimator.c says why), and libm's
 * in the double build.
 */
#ifndef EBIKE_REAL_H
#define EBIKE_REAL_H

#include <math.h>

#ifdef EBIKE_USE_DOUBLE
#define EBIKE_REAL double
#define EBIKE_C(x) x
#define R_SQRT sqrt
#define R_FABS fabs
#else
#define EBIKE_REAL float
/* A literal of the build's type: EBIKE_C(0.5) is 0.5f in a float build. */
#define EBIKE_C(x) x##f
#define R_SQRT sqrtf
#define R_FABS fabsf
#endif

typedef EBIKE_REAL ebike_real;

#endif /* EBIKE_REAL_H */
