/*
 * ebike_math.h - the kit's own sin/cos, exp, expm1 and atan2 in the float build
 * (libm's in the double build), defined in ebike_estimator.c and shared with
 * ebike_improved.c. Internal to the kit: accurate for the arguments the
 * estimators give them (a few radians; exponents <= 0), see ebike_estimator.c.
 */
#ifndef EBIKE_MATH_H
#define EBIKE_MATH_H

#include "ebike_real.h"

void ebike_sincos(ebike_real x, ebike_real *s, ebike_real *c);
ebike_real ebike_exp(ebike_real x);
ebike_real ebike_expm1(ebike_real x);
ebike_real ebike_atan2(ebike_real y, ebike_real x);

#endif /* EBIKE_MATH_H */
