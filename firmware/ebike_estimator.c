/*
 * ebike_estimator.c - the paper's observer and the assist command
 * (ebike_estimator.h; the math: docs/observer.md, the firmware notes:
 * docs/firmware.md). Portable C99, no malloc, libm only.
 */
#include "ebike_estimator.h"
#include "ebike_math.h"

#include <string.h>

typedef ebike_real real;
typedef ebike_cplx cplx;

#define R(x) EBIKE_C(x)
#define GRAVITY ((real)EBIKE_GRAVITY_MPS2)

/* -- complex helpers (no <complex.h>: not every embedded libm has it) ---------------------- */

static cplx cx(real re, real im)
{
    cplx z;
    z.re = re;
    z.im = im;
    return z;
}

static cplx c_add(cplx a, cplx b) { return cx(a.re + b.re, a.im + b.im); }
static cplx c_sub(cplx a, cplx b) { return cx(a.re - b.re, a.im - b.im); }
static cplx c_mul(cplx a, cplx b)
{
    return cx(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re);
}
static cplx c_scale(cplx a, real s) { return cx(a.re * s, a.im * s); }
static cplx c_conj(cplx a) { return cx(a.re, -a.im); }
static cplx c_div(cplx a, cplx b)
{
    real d = b.re * b.re + b.im * b.im;
    return cx((a.re * b.re + a.im * b.im) / d, (a.im * b.re - a.re * b.im) / d);
}
static real c_abs2(cplx a) { return a.re * a.re + a.im * a.im; }

/*
 * sin and cos, e^x and e^x - 1 for the step coefficients, atan2 for the angles. The
 * double build uses libm. The float build has its own: on a Cortex-M, newlib's
 * sinf/cosf bring a 2.6 KB argument reduction for |x| up to 1e38, expm1f, expf and
 * atan2f + atanf 0.6, 0.6 and 0.8 KB, while the arguments here are Im(mu) h and mu h,
 * a few radians at most for any step that is not a restart (for larger ones the
 * coefficients they rotate have decayed to 0 in float anyway), and the kit's versions
 * are as accurate as newlib's on them (tests/firmware hold every float coefficient to
 * the double one within 1e-5 relative, and the angles to the Python's).
 */
#ifdef EBIKE_USE_DOUBLE
void ebike_sincos(real x, real *s, real *c)
{
    *s = sin(x);
    *c = cos(x);
}

real ebike_expm1(real x) { return expm1(x); }
real ebike_exp(real x) { return exp(x); }
real ebike_atan2(real y, real x) { return atan2(y, x); }
#else
void ebike_sincos(real x, real *s, real *c)
{
    /* x = k pi/2 + r, |r| <= pi/4, pi/2 in three parts (Cody-Waite; k exact up to 2^16) */
    real fk = x * R(0.636619772367581343) + (x >= 0 ? R(0.5) : R(-0.5));
    long k = (long)fk;
    real r = (((x - (real)k * R(1.5703125)) - (real)k * R(4.837512969970703125e-4)) -
              (real)k * R(7.54978995489188216e-8));
    real r2 = r * r;
    /* Taylor to r^9 and r^10: truncation below 2e-9 on |r| <= pi/4 */
    real sr = r * (R(1.0) + r2 * (R(-1.0) / R(6.0) + r2 * (R(1.0) / R(120.0) +
              r2 * (R(-1.0) / R(5040.0) + r2 * (R(1.0) / R(362880.0))))));
    real cr = R(1.0) + r2 * (R(-0.5) + r2 * (R(1.0) / R(24.0) + r2 * (R(-1.0) / R(720.0) +
              r2 * (R(1.0) / R(40320.0) + r2 * (R(-1.0) / R(3628800.0))))));
    switch (k & 3) {
    case 0: *s = sr; *c = cr; break;
    case 1: *s = cr; *c = -sr; break;
    case 2: *s = -sr; *c = -cr; break;
    default: *s = -cr; *c = sr; break;
    }
}

/* e^x: x = k ln 2 + r, |r| <= ln 2 / 2, Taylor to r^7 (truncation below 5e-9), times 2^k put
 * straight into the exponent bits (in two halves, so that k down to -149 gives denormals). */
real ebike_exp(real x)
{
    real fk, r, p, scale;
    long k;
    uint32_t bits;
    if (x < R(-103.0)) {
        return R(0.0);
    }
    if (x > R(88.0)) {
        x = R(88.0); /* never reached here: every exponent is Re(lambda) h <= 0 */
    }
    fk = x * R(1.44269504088896341) + (x >= 0 ? R(0.5) : R(-0.5));
    k = (long)fk;
    r = (x - (real)k * R(0.693359375)) - (real)k * R(-2.12194440e-4);
    p = R(1.0) + r * (R(1.0) + r * (R(0.5) + r * (R(1.0) / R(6.0) + r * (R(1.0) / R(24.0) +
        r * (R(1.0) / R(120.0) + r * (R(1.0) / R(720.0) + r * (R(1.0) / R(5040.0))))))));
    bits = (uint32_t)(k / 2 + 127) << 23;
    memcpy(&scale, &bits, sizeof scale);
    p *= scale;
    bits = (uint32_t)(k - k / 2 + 127) << 23;
    memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

real ebike_expm1(real x)
{
    if (R_FABS(x) < R(0.5)) { /* Taylor to x^8: truncation below 2e-8 relative */
        return x * (R(1.0) + x * (R(0.5) + x * (R(1.0) / R(6.0) + x * (R(1.0) / R(24.0) +
               x * (R(1.0) / R(120.0) + x * (R(1.0) / R(720.0) + x * (R(1.0) / R(5040.0) +
               x * (R(1.0) / R(40320.0)))))))));
    }
    return ebike_exp(x) - R(1.0); /* |e^x - 1| > 0.39: no cancellation */
}

/*
 * atan2 for roll and pitch, 760 bytes less than newlib's atan2f + atanf. The ratio
 * a = min/max of |y|, |x| is in [0, 1]; above tan(pi/12), atan a = pi/6 + atan t with
 * t = (sqrt3 a - 1) / (a + sqrt3), |t| <= tan(pi/12); then a Taylor polynomial to t^13
 * (truncation below 2e-10) and the octant. Absolute error about 1e-7 rad (1 to 2 ulp
 * of pi).
 */
real ebike_atan2(real y, real x)
{
    real ax = R_FABS(x), ay = R_FABS(y), a, t, t2, r;
    int reduced;
    if (ay == 0 && ax == 0) {
        return x < 0 ? (y < 0 ? R(-3.14159265358979324) : R(3.14159265358979324)) : y;
    }
    a = ax >= ay ? ay / ax : ax / ay;
    reduced = a > R(0.267949192431122706);
    t = reduced ? (a * R(1.73205080756887729) - R(1.0)) / (a + R(1.73205080756887729)) : a;
    t2 = t * t;
    r = t * (R(1.0) + t2 * (R(-1.0) / R(3.0) + t2 * (R(1.0) / R(5.0) + t2 * (R(-1.0) / R(7.0) +
        t2 * (R(1.0) / R(9.0) + t2 * (R(-1.0) / R(11.0) + t2 * (R(1.0) / R(13.0))))))));
    if (reduced) {
        r += R(0.523598775598298873); /* pi / 6 */
    }
    if (ay > ax) {
        r = R(1.57079632679489662) - r;
    }
    if (x < 0) {
        r = R(3.14159265358979324) - r;
    }
    return y < 0 ? -r : r;
}
#endif

/* e^z */
static cplx c_exp(cplx z)
{
    real m = ebike_exp(z.re), s, c;
    ebike_sincos(z.im, &s, &c);
    return cx(m * c, m * s);
}

/* e^z - 1 without cancellation for small |z|: with s, c = sin, cos(y/2),
 * e^z - 1 = expm1(x) cos y + (cos y - 1) + i e^x sin y, cos y - 1 = -2 s^2, sin y = 2 s c. */
static cplx c_expm1(cplx z)
{
    real s, c, cos_y;
    ebike_sincos(R(0.5) * z.im, &s, &c);
    cos_y = R(1.0) - R(2.0) * s * s;
    return cx(ebike_expm1(z.re) * cos_y - R(2.0) * s * s, ebike_exp(z.re) * R(2.0) * s * c);
}

/* phi(lambda, h) = (e^{lambda h} - 1) / lambda */
static cplx c_phi(cplx lambda, real h)
{
    return c_div(c_expm1(c_scale(lambda, h)), lambda);
}

/* -- configuration --------------------------------------------------------------------------- */

void ebike_config_default(ebike_config *cfg)
{
    cfg->total_mass_kg = R(96.0);
    cfg->bike_mass_kg = R(26.0);
    cfg->sensor_to_rear_axle_m = R(0.5);
    cfg->assist_ratio = R(0.244);
    cfg->rolling_coeff = R(0.015);
    cfg->compensation_mass_fraction = R(0.9);
    cfg->max_force_N = R(120.0);
    cfg->min_speed_mps = R(0.5);
    cfg->alpha_rad_s = R(1.0);
    cfg->pole_radius_rad_s = R(1.0);
    cfg->max_gap_s = R(0.5);
    cfg->nominal_step_us = 10000u;
    cfg->allow_regen = 0;
}

int ebike_config_check(const ebike_config *cfg)
{
    /* The rules of ebike_viz.config.validate, in its order; written so that NaN fails. */
    if (cfg == NULL) {
        return EBIKE_ERR_NULL;
    }
    if (!(cfg->total_mass_kg > 0) || !(cfg->bike_mass_kg > 0) ||
        !(cfg->bike_mass_kg < cfg->total_mass_kg)) {
        return EBIKE_ERR_MASS;
    }
    if (!(cfg->sensor_to_rear_axle_m >= 0 && cfg->sensor_to_rear_axle_m <= 3)) {
        return EBIKE_ERR_ELL;
    }
    if (!(cfg->assist_ratio >= 0 && cfg->assist_ratio < cfg->bike_mass_kg / cfg->total_mass_kg)) {
        return EBIKE_ERR_ASSIST_RATIO;
    }
    if (!(cfg->rolling_coeff >= 0 && cfg->rolling_coeff < 1) ||
        !(cfg->compensation_mass_fraction >= 0 && cfg->compensation_mass_fraction <= 1) ||
        !(cfg->max_force_N > 0) || !(cfg->min_speed_mps >= 0)) {
        return EBIKE_ERR_ASSIST;
    }
    if (!(cfg->alpha_rad_s > 0 && cfg->alpha_rad_s <= 100) ||
        !(cfg->pole_radius_rad_s > 0 && cfg->pole_radius_rad_s <= 100) ||
        !(cfg->max_gap_s > 0)) {
        return EBIKE_ERR_OBSERVER;
    }
    if (cfg->nominal_step_us == 0) {
        return EBIKE_ERR_RATE;
    }
    return EBIKE_OK;
}

/* -- assist command, eq. (2) ----------------------------------------------------------------- */

void ebike_assist_init(ebike_assist *a, const ebike_config *cfg)
{
    a->mass_gain = cfg->assist_ratio * cfg->total_mass_kg;
    a->comp_mass = cfg->compensation_mass_fraction * cfg->total_mass_kg;
    a->friction_gain = cfg->rolling_coeff * a->comp_mass;
    a->max_force_N = cfg->max_force_N;
    a->min_speed_mps = cfg->min_speed_mps;
    a->lower_N = cfg->allow_regen ? -cfg->max_force_N : R(0.0);
}

void ebike_assist_command(const ebike_assist *a, ebike_real accel_mps2, ebike_real g_s3_mps2,
                          ebike_real wheel_speed_mps, ebike_outputs *out)
{
    real n2 = GRAVITY * GRAVITY - g_s3_mps2 * g_s3_mps2;
    real command;
    out->mass_N = a->mass_gain * accel_mps2;
    out->gravity_N = -a->comp_mass * g_s3_mps2;
    out->friction_N = a->friction_gain * R_SQRT(n2 > 0 ? n2 : R(0.0));
    out->demand_N = out->mass_N + out->gravity_N + out->friction_N;
    /* In ebike_viz.assist's order: no assist when (nearly) stopped, then the clip. */
    command = wheel_speed_mps >= a->min_speed_mps ? out->demand_N : R(0.0);
    if (command < a->lower_N) {
        command = a->lower_N;
    }
    if (command > a->max_force_N) {
        command = a->max_force_N;
    }
    out->motor_force_N = command;
}

/* -- gain design (eq. 13-15, docs/observer.md section 3) ------------------------------------- */

int ebike_observer_init(ebike_observer *obs, const ebike_config *cfg)
{
    real alpha, w, sigma, lb[6], gb[9];
    cplx mu, wpm, norm;
    int rc, i, j;
    real gap_us;
    if (obs == NULL) {
        return EBIKE_ERR_NULL;
    }
    rc = ebike_config_check(cfg);
    if (rc != EBIKE_OK) {
        return rc;
    }
    memset(obs, 0, sizeof *obs);
    alpha = cfg->alpha_rad_s;
    w = cfg->pole_radius_rad_s;
    obs->ell = cfg->sensor_to_rear_axle_m;

    /* L_a = sigma [[-1, 1], [-1, -1]], sigma = w / sqrt 2: eigenvalues -sigma +- j sigma. */
    sigma = w / R_SQRT(R(2.0));
    obs->la[0] = -sigma;
    obs->la[1] = sigma;
    obs->la[2] = -sigma;
    obs->la[3] = -sigma;
    /* L_b = [[0, -w^2], [w - alpha, -w^2], [0, -w]]: eig(N + L_b R) = Butterworth(3, w). */
    lb[0] = R(0.0);
    lb[1] = -w * w;
    lb[2] = w - alpha;
    lb[3] = -w * w;
    lb[4] = R(0.0);
    lb[5] = -w;
    /* z' = F z + G_b [w2 m1 - w1 m2, m3, v] */
    gb[0] = R(1.0);
    gb[1] = -lb[0];
    gb[2] = -lb[1];
    gb[3] = R(0.0);
    gb[4] = -alpha - lb[2];
    gb[5] = -lb[3];
    gb[6] = R(0.0);
    gb[7] = R(-1.0) - lb[4];
    gb[8] = -lb[5];

    /*
     * The modal form in closed form. With this L_b, F = N + L_b R = [[0, 0, -w^2],
     * [w, -w, -w^2], [1, 0, -w]] (alpha cancels, as it does in G_b), with eigenvalues
     * -w and mu, mu* (mu^2 + w mu + w^2 = 0, the Butterworth pair):
     *   mu_r = -w:  right (0, 1, 0), left (-1, 1, 0);
     *   mu:         right (w + mu, w mu / (w + mu), 1), left (1, 0, mu) / (w + 2 mu).
     * L_a's pair nu = sigma (-1 + j): right (1, j), left (1, -j) / 2.
     * (docs/firmware.md; tests/firmware check the result against ebike_viz.observer.)
     * Change L_b and these must change with it.
     */
    obs->mu_r = -w;
    mu = cx(R(-0.5) * w, R(0.8660254037844386) * w);
    obs->mu_c = mu;
    obs->nu = cx(-sigma, sigma);
    obs->v_r[0] = R(0.0);
    obs->v_r[1] = R(1.0);
    obs->v_r[2] = R(0.0);
    obs->vi_r[0] = R(-1.0);
    obs->vi_r[1] = R(1.0);
    obs->vi_r[2] = R(0.0);
    wpm = c_add(cx(w, R(0.0)), mu);
    obs->v_c[0] = wpm;
    obs->v_c[1] = c_div(c_scale(mu, w), wpm);
    obs->v_c[2] = cx(R(1.0), R(0.0));
    norm = c_add(cx(w, R(0.0)), c_scale(mu, R(2.0)));
    obs->vi_c[0] = c_div(cx(R(1.0), R(0.0)), norm);
    obs->vi_c[1] = cx(R(0.0), R(0.0));
    obs->vi_c[2] = c_div(mu, norm);
    obs->wc[0] = cx(R(1.0), R(0.0));
    obs->wc[1] = cx(R(0.0), R(1.0));
    obs->wi[0] = cx(R(0.5), R(0.0));
    obs->wi[1] = cx(R(0.0), R(-0.5));
    /* modal drives of the z block: beta = vi G_b w */
    for (j = 0; j < 3; j++) {
        real sr = R(0.0);
        cplx sc = cx(R(0.0), R(0.0));
        for (i = 0; i < 3; i++) {
            sr += obs->vi_r[i] * gb[3 * i + j];
            sc = c_add(sc, c_scale(obs->vi_c[i], gb[3 * i + j]));
        }
        obs->br[j] = sr;
        obs->bc[j] = sc;
    }

    /* ebike_viz.observer restarts when a step is longer than max_gap_s: n us with
     * n > floor(max_gap_s 1e6). Capped below 2^31 us so that time running backwards (a huge
     * unsigned step) always restarts. In ebike_real: no double arithmetic in a float build. */
    gap_us = cfg->max_gap_s * R(1e6);
    obs->max_gap_us = gap_us >= R(2147483520.0) ? 2147483520u : (uint32_t)gap_us; /* floor */

    ebike_assist_init(&obs->assist, cfg);
    ebike_step_coef_compute(obs, cfg->nominal_step_us, &obs->coef[0]);
    obs->next_slot = 1;
    obs->recomputes = 0;
    obs->started = 0;
    return EBIKE_OK;
}

void ebike_observer_reset(ebike_observer *obs)
{
    obs->started = 0;
}

/* -- exact discretisation (docs/observer.md section 5) --------------------------------------- */

/* Terms of the series below: truncation under 2e-8 (float) or 1e-19 (double) relative. */
#ifdef EBIKE_USE_DOUBLE
#define D2_TERMS 17
#else
#define D2_TERMS 9
#endif

/*
 * D2 = int_0^h e^{nu(h-tau)} phi(mu, tau) dtau = (D1 - phi(nu, h)) / mu. That difference
 * cancels when |mu h| is small (relative error eps / |mu h|: 1e-4 in float at 1 kHz), so
 * there D2 = h^2 e[0, nu h, mu h], the second divided difference of exp, summed as
 * sum_k h_k(a, b) / (k + 2)! with h_k = sum_{i+j=k} a^i b^j (h_k = b^k + a h_{k-1}).
 */
static cplx d2_coef(cplx nu, cplx mu, real h, cplx d1, cplx phi_n)
{
    cplx a = c_scale(nu, h), b = c_scale(mu, h);
    if (c_abs2(a) <= R(0.25) && c_abs2(b) <= R(0.25)) {
        cplx hk = cx(R(1.0), R(0.0)), bk = hk, sum = cx(R(0.5), R(0.0));
        real inv_fact = R(0.5); /* 1 / (k + 2)! */
        int k;
        for (k = 1; k < D2_TERMS; k++) {
            bk = c_mul(bk, b);
            hk = c_add(bk, c_mul(a, hk));
            inv_fact /= (real)(k + 2);
            sum = c_add(sum, c_scale(hk, inv_fact));
        }
        return c_scale(sum, h * h);
    }
    return c_div(c_sub(d1, phi_n), mu);
}

void ebike_step_coef_compute(const ebike_observer *obs, uint32_t step_us, ebike_step_coef *c)
{
    real h = (real)step_us * R(1e-6);
    cplx mus[3], e_n;
    cplx weights[3];
    int j;
    c->step_us = step_us;
    /* e^{lambda h} - 1, not e^{lambda h}: see the recurrences in ebike_observer_step. */
    c->em1_r = ebike_expm1(obs->mu_r * h);
    c->phi_r = c->em1_r / obs->mu_r;
    c->em1_c = c_expm1(c_scale(obs->mu_c, h));
    c->phi_c = c_div(c->em1_c, obs->mu_c);
    c->em1_n = c_expm1(c_scale(obs->nu, h));
    c->phi_n = c_div(c->em1_n, obs->nu);
    e_n = c_exp(c_scale(obs->nu, h)); /* not 1 + em1_n: that cancels once e^{nu h} is small */
    mus[0] = cx(obs->mu_r, R(0.0));
    mus[1] = obs->mu_c;
    mus[2] = c_conj(obs->mu_c);
    weights[0] = cx(obs->v_r[1], R(0.0)); /* V[1, j]: the a_lpf row of F's eigenvectors */
    weights[1] = obs->v_c[1];
    weights[2] = c_conj(obs->v_c[1]);
    for (j = 0; j < 3; j++) {
        /* D1 = (e^{mu h} - e^{nu h}) / (mu - nu) = e^{nu h} phi(mu - nu, h): no cancellation. */
        cplx d1 = c_mul(e_n, c_phi(c_sub(mus[j], obs->nu), h));
        cplx d2 = d2_coef(obs->nu, mus[j], h, d1, c->phi_n);
        c->d1[j] = c_mul(weights[j], d1);
        c->d2[j] = c_mul(weights[j], d2);
    }
}

static const ebike_step_coef *coef_for(ebike_observer *obs, uint32_t step_us)
{
    int i;
    ebike_step_coef *slot;
    for (i = 0; i < EBIKE_STEP_SLOTS; i++) {
        if (obs->coef[i].step_us == step_us) {
            return &obs->coef[i];
        }
    }
#if EBIKE_STEP_SLOTS > 1
    slot = &obs->coef[obs->next_slot];
    obs->next_slot = (uint8_t)(obs->next_slot + 1 < EBIKE_STEP_SLOTS ? obs->next_slot + 1 : 1);
#else
    slot = &obs->coef[0]; /* one slot: the nominal step is recomputed after any other */
#endif
    ebike_step_coef_compute(obs, step_us, slot);
    obs->recomputes++;
    return slot;
}

/* Modal coordinates from a state x = [g1, g2, g3, a_lpf, v]. */
static void set_state(ebike_observer *obs, const real x[5])
{
    int i;
    obs->q_r = R(0.0);
    obs->q_c = cx(R(0.0), R(0.0));
    for (i = 0; i < 3; i++) {
        obs->q_r += obs->vi_r[i] * x[2 + i];
        obs->q_c = c_add(obs->q_c, c_scale(obs->vi_c[i], x[2 + i]));
    }
    obs->p = c_add(c_scale(obs->wi[0], x[0]), c_scale(obs->wi[1], x[1]));
}

/* x from the modal coordinates: y = 2 Re(wc p), z = v_r q_r + 2 Re(v_c q_c). */
static void physical(const ebike_observer *obs, real x[5])
{
    int i;
    for (i = 0; i < 2; i++) {
        x[i] = R(2.0) * (obs->wc[i].re * obs->p.re - obs->wc[i].im * obs->p.im);
    }
    for (i = 0; i < 3; i++) {
        x[2 + i] = obs->v_r[i] * obs->q_r +
                   R(2.0) * (obs->v_c[i].re * obs->q_c.re - obs->v_c[i].im * obs->q_c.im);
    }
}

int ebike_observer_state(const ebike_observer *obs, ebike_real x[5])
{
    int i;
    if (!obs->started) {
        for (i = 0; i < 5; i++) {
            x[i] = R(0.0);
        }
        return 0;
    }
    physical(obs, x);
    return 1;
}

void ebike_observer_step(ebike_observer *obs, const ebike_sample *s, ebike_outputs *out)
{
    real x[5], as1, as2, as3, w1, w2, w3, v, cz, m1, m2, m3, r12sq, r12;
    uint32_t step_us = s->t_us - obs->t_prev_us; /* unsigned: the clock's wrap is free */
    int restart;

    /* Paper frame from bike FLU: a_s = -S f, omega = S w, S = [[0,0,1],[0,-1,0],[1,0,0]]. */
    as1 = -s->accel_mps2[2];
    as2 = s->accel_mps2[1];
    as3 = -s->accel_mps2[0];
    w1 = s->gyro_radps[2];
    w2 = -s->gyro_radps[1];
    w3 = s->gyro_radps[0];
    v = (s->flags & EBIKE_SAMPLE_SPEED_STALE) ? R(0.0) : s->speed_mps;
    /* Centrifugal estimate a_c = (0, v w1, l w1^2), section IV-A; m = a_s - a_c. */
#ifdef EBIKE_FAULT_FLIP_CENTRIPETAL
    cz = -obs->ell * w1 * w1; /* deliberately wrong: the agreement test must catch this */
#else
    cz = obs->ell * w1 * w1;
#endif
    m1 = as1;
    m2 = as2 - v * w1;
    m3 = as3 - cz;

    restart = !obs->started || (s->flags & EBIKE_SAMPLE_NEW_SEGMENT) || step_us > obs->max_gap_us;
    obs->t_prev_us = s->t_us;
    if (restart) {
        /* Initialise from this sample: g = m, a_lpf = 0, v = wheel speed (section 6). */
        x[0] = m1;
        x[1] = m2;
        x[2] = m3;
        x[3] = R(0.0);
        x[4] = v;
        set_state(obs, x);
        obs->started = 1;
    } else {
        if (step_us != 0) { /* a zero step changes nothing (e^0 = 1, phi = D1 = D2 = 0) */
            const ebike_step_coef *k = coef_for(obs, step_us);
            /* z block input w = [w2 m1 - w1 m2, m3, v]; modal drives beta = vi G_b w */
            real w_rot = w2 * m1 - w1 * m2;
            real beta_r = obs->br[0] * w_rot + obs->br[1] * m3 + obs->br[2] * v;
            cplx beta_c = c_add(c_add(c_scale(obs->bc[0], w_rot), c_scale(obs->bc[1], m3)),
                                c_scale(obs->bc[2], v));
            /* y block: c = [w3 m2 - w2 m3, -w3 m1 + w1 m3] - L_a [m1, m2], b = [-w2, w1] */
            real c1 = w3 * m2 - w2 * m3 - (obs->la[0] * m1 + obs->la[1] * m2);
            real c2 = w1 * m3 - w3 * m1 - (obs->la[2] * m1 + obs->la[3] * m2);
            cplx gamma = c_add(c_scale(obs->wi[0], c1), c_scale(obs->wi[1], c2));
            cplx bb = c_sub(c_scale(obs->wi[1], w1), c_scale(obs->wi[0], w2));
            /* int_0^h e^{nu(h-tau)} a_lpf(tau) dtau over the same interval, old q */
            cplx a_int = c_add(
                c_add(c_add(c_scale(k->d1[0], obs->q_r), c_scale(k->d2[0], beta_r)),
                      c_add(c_mul(k->d1[1], obs->q_c), c_mul(k->d2[1], beta_c))),
                c_add(c_mul(k->d1[2], c_conj(obs->q_c)), c_mul(k->d2[2], c_conj(beta_c))));
            /* s += (e^{lambda h} - 1) s + drive: the fixed point -drive / (e^{lambda h} - 1)
             * then carries the relative rounding of e^{lambda h} - 1, not of e^{lambda h}
             * (100 times larger at 100 Hz: a 2e-4 degree roll bias in float). */
            obs->q_r += k->em1_r * obs->q_r + k->phi_r * beta_r;
            obs->q_c = c_add(obs->q_c, c_add(c_mul(k->em1_c, obs->q_c), c_mul(k->phi_c, beta_c)));
            obs->p = c_add(obs->p, c_add(c_add(c_mul(k->em1_n, obs->p), c_mul(k->phi_n, gamma)),
                                         c_mul(bb, a_int)));
        }
        physical(obs, x);
    }

    out->g_s[0] = x[0];
    out->g_s[1] = x[1];
    out->g_s[2] = x[2];
    out->a_lpf = x[3];
    out->v = x[4];
    /* g_s = (-g c_theta c_psi, g s_theta c_psi, -g s_psi): theta = atan2(g2, -g1),
     * psi = atan2(-g3, sqrt(g1^2 + g2^2)) (docs/observer.md, section 1). */
    r12sq = x[0] * x[0] + x[1] * x[1];
    r12 = R_SQRT(r12sq);
    out->roll_rad = ebike_atan2(x[1], -x[0]);
    out->pitch_rad = ebike_atan2(-x[2], r12);
    /* Eq. (16) with c_theta = -g1/r12, s_theta = g2/r12, c_psi = r12/|g|: no sin or cos. */
    if (r12sq > 0) {
        out->yaw_rate_radps = -(w1 * x[0] + w2 * x[1]) * R_SQRT(r12sq + x[2] * x[2]) / r12sq;
    } else {
        out->yaw_rate_radps = R(0.0); /* g along Z_s (bike on its nose): undefined */
    }
    out->accel_mps2 = x[2] - as3 + cz; /* eq. (17) */
    ebike_assist_command(&obs->assist, out->accel_mps2, x[2], v, out);
    out->restart = (uint8_t)(restart ? 1 : 0);
}

size_t ebike_observer_run(ebike_observer *obs, size_t n, const ebike_sample *samples,
                          ebike_outputs *outs)
{
    size_t i;
    for (i = 0; i < n; i++) {
        ebike_observer_step(obs, &samples[i], &outs[i]);
    }
    return n;
}
