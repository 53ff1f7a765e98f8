/*
 * ebike_estimator.h - the paper's 5-state observer (Huang, Dai, Yeh,
 * section IV) and the assist command of eq. (2), for a microcontroller.
 *
 * The same estimator as ebike_viz/observer.py, discretised the same way
 * (docs/observer.md, section 5): the observer splits into two constant
 * linear blocks, z = [g3, a_lpf, v] and y = [g1, g2], solved exactly in their
 * modal coordinates for inputs held over the interval that ends at each
 * sample. The step coefficients for the nominal rate are computed once by
 * ebike_observer_init(); a step of any other length recomputes them
 * (docs/firmware.md, "Varying steps"). No malloc, libm only.
 *
 * Main loop (docs/firmware.md has a complete one):
 *
 *     static ebike_observer obs;
 *     ebike_config cfg;
 *     ebike_config_default(&cfg);          then set masses, l, rate ...
 *     if (ebike_observer_init(&obs, &cfg) != EBIKE_OK) { ... }
 *     for (;;) {                            one IMU sample:
 *         ebike_sample s = { t_us, {fx, fy, fz}, {wx, wy, wz}, speed, flags };
 *         ebike_outputs out;
 *         ebike_observer_step(&obs, &s, &out);
 *         motor_set_force(out.motor_force_N);
 *     }
 *
 * Frames: input accel/gyro are in the bike frame FLU (forward, left, up),
 * SI units; accel is specific force (still and level: +9.81 on up). The
 * outputs g_s and the angles follow the paper (X_s up, Y_s right, Z_s
 * forward; roll > 0 leaning right, pitch > 0 nose up, yaw rate > 0 left).
 *
 * The improved estimator (docs/estimators.md) is ebike_improved.h: it takes
 * the same ebike_sample, fills the same ebike_outputs and shares
 * ebike_assist_command().
 */
#ifndef EBIKE_ESTIMATOR_H
#define EBIKE_ESTIMATOR_H

#include <stddef.h>
#include <stdint.h>

#include "ebike_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Standard gravity, as the protocol's 1 g (the paper rounds to 9.8). */
#define EBIKE_GRAVITY_MPS2 9.80665

/* Step-coefficient sets kept: the nominal step plus (EBIKE_STEP_SLOTS - 1)
 * recently used other steps. 2 keeps the state under 512 bytes in float. */
#ifndef EBIKE_STEP_SLOTS
#define EBIKE_STEP_SLOTS 2
#endif
#if EBIKE_STEP_SLOTS < 1 || EBIKE_STEP_SLOTS > 255
#error "EBIKE_STEP_SLOTS must be 1 to 255"
#endif

/* ebike_sample.flags */
#define EBIKE_SAMPLE_SPEED_STALE 0x01u /* no encoder edge for 0.5 s: speed is taken as 0 */
#define EBIKE_SAMPLE_NEW_SEGMENT 0x02u /* restart here (host replays: a firmware reboot) */

/* Return codes of ebike_observer_init / ebike_config_check. */
#define EBIKE_OK 0
#define EBIKE_ERR_NULL (-1)
#define EBIKE_ERR_MASS (-2)        /* masses not positive, or bike not lighter than bike + rider */
#define EBIKE_ERR_ELL (-3)         /* sensor_to_rear_axle_m outside [0, 3] */
#define EBIKE_ERR_ASSIST_RATIO (-4) /* not 0 <= eta < m_b / M (paper appendix) */
#define EBIKE_ERR_ASSIST (-5)      /* rolling_coeff, fraction, max force or min speed */
#define EBIKE_ERR_OBSERVER (-6)    /* alpha, pole radius outside (0, 100], max gap <= 0 */
#define EBIKE_ERR_RATE (-7)        /* nominal_step_us == 0 */

typedef struct {
    /* [bike] */
    ebike_real total_mass_kg;         /* M, bike + rider */
    ebike_real bike_mass_kg;          /* m_b */
    ebike_real sensor_to_rear_axle_m; /* l */
    /* [assist] */
    ebike_real assist_ratio; /* eta, below m_b / M */
    ebike_real rolling_coeff; /* f_r */
    ebike_real compensation_mass_fraction;
    ebike_real max_force_N;
    ebike_real min_speed_mps;
    /* [observer] */
    ebike_real alpha_rad_s;       /* alpha */
    ebike_real pole_radius_rad_s; /* omega_o, Butterworth radius of the observer poles */
    ebike_real max_gap_s;         /* longer gaps restart the observer */
    uint32_t nominal_step_us;     /* the fixed step precomputed at init (10000 = 100 Hz) */
    uint8_t allow_regen;          /* negative force only if non-zero */
} ebike_config;

typedef struct {
    uint32_t t_us;                /* firmware clock when the IMU sample was taken (wraps) */
    ebike_real accel_mps2[3];     /* specific force, bike frame FLU */
    ebike_real gyro_radps[3];     /* body rate, bike frame FLU */
    ebike_real speed_mps;         /* wheel speed from the encoder edge period */
    uint8_t flags;                /* EBIKE_SAMPLE_* */
} ebike_sample;

typedef struct {
    ebike_real g_s[3];          /* x1..x3: gravity in the paper's sensor frame, m/s^2 */
    ebike_real a_lpf;           /* x4, m/s^2 */
    ebike_real v;               /* x5, m/s */
    ebike_real roll_rad;        /* theta */
    ebike_real pitch_rad;       /* psi */
    ebike_real yaw_rate_radps;  /* eq. (16) */
    ebike_real accel_mps2;      /* eq. (17) */
    ebike_real mass_N;          /* eta M a */
    ebike_real gravity_N;       /* -M' x3 */
    ebike_real friction_N;      /* f_r M' sqrt(g^2 - x3^2) */
    ebike_real demand_N;        /* eq. (2), unlimited */
    ebike_real motor_force_N;   /* the command after the limits */
    uint8_t restart;            /* the observer (re)started at this sample */
} ebike_outputs;

/* The assist command's parameters (eq. 2 and the limits), shared by estimators. */
typedef struct {
    ebike_real mass_gain;     /* eta M */
    ebike_real comp_mass;     /* M' = fraction M */
    ebike_real friction_gain; /* f_r M' */
    ebike_real max_force_N;
    ebike_real min_speed_mps;
    ebike_real lower_N;       /* -max_force_N with regen, else 0 */
} ebike_assist;

typedef struct {
    ebike_real re, im;
} ebike_cplx;

/* Exact zero-order-hold coefficients for one step h (docs/observer.md, section 5). */
typedef struct {
    uint32_t step_us;      /* 0: slot empty */
    ebike_real em1_r, phi_r; /* e^{mu_r h} - 1, (e^{mu_r h} - 1) / mu_r */
    ebike_cplx em1_c, phi_c; /* the same for mu_c */
    ebike_cplx em1_n, phi_n; /* the same for nu (L_a) */
    ebike_cplx d1[3], d2[3]; /* V[1,j] D1(nu, mu_j, h), V[1,j] D2(nu, mu_j, h) */
} ebike_step_coef;

typedef struct {
    /* gains and modal form, from ebike_observer_init */
    ebike_real ell;
    ebike_real la[4];    /* L_a row-major */
    ebike_real br[3];    /* beta_r = br . w */
    ebike_cplx bc[3];    /* beta_c = bc . w */
    ebike_cplx wi[2];    /* p = wi . y  (row of W^-1) */
    ebike_cplx wc[2];    /* y = 2 Re(wc p) */
    ebike_real v_r[3];   /* z = v_r q_r + 2 Re(v_c q_c) */
    ebike_cplx v_c[3];
    ebike_real vi_r[3];  /* q_r = vi_r . z */
    ebike_cplx vi_c[3];  /* q_c = vi_c . z */
    ebike_real mu_r;
    ebike_cplx mu_c, nu;
    uint32_t max_gap_us;
    ebike_assist assist;
    ebike_step_coef coef[EBIKE_STEP_SLOTS]; /* [0] nominal step */
    /* state between samples */
    ebike_real q_r;
    ebike_cplx q_c, p;
    uint32_t t_prev_us;
    uint8_t started;     /* 0 until the first sample */
    uint8_t next_slot;   /* round robin over coef[1..] */
    uint32_t recomputes; /* step coefficient recomputations since init (diagnostics) */
} ebike_observer;

/* The defaults of ebike_viz/config.py, 100 Hz nominal. */
void ebike_config_default(ebike_config *cfg);
/* EBIKE_OK or the EBIKE_ERR_* of the first impossible value (ebike_viz.config.validate). */
int ebike_config_check(const ebike_config *cfg);

/* Design the gains, precompute the nominal step; the next sample starts the observer. */
int ebike_observer_init(ebike_observer *obs, const ebike_config *cfg);
/* Forget the state: the next sample restarts the observer (as after a reboot). */
void ebike_observer_reset(ebike_observer *obs);
/*
 * Take one sample in and write its estimates and assist command.
 * The first sample, EBIKE_SAMPLE_NEW_SEGMENT, a step longer than max_gap_s
 * or time running backwards (an unsigned step past 2^31 us; the u32 clock's
 * wrap itself is handled) restart the observer from this sample:
 * g = a_s - a_c, a_lpf = 0, v = wheel speed.
 */
void ebike_observer_step(ebike_observer *obs, const ebike_sample *s, ebike_outputs *out);
/* ebike_observer_step over n samples (batch calls from a host, e.g. ctypes). Returns n. */
size_t ebike_observer_run(ebike_observer *obs, size_t n, const ebike_sample *samples,
                          ebike_outputs *outs);
/* The state x = [g_s1, g_s2, g_s3, a_lpf, v]; 0 before the first sample. */
int ebike_observer_state(const ebike_observer *obs, ebike_real x[5]);

/* Compute coefficients for a step (ebike_observer_step does this itself when needed). */
void ebike_step_coef_compute(const ebike_observer *obs, uint32_t step_us, ebike_step_coef *c);

/* Eq. (2) plus the limits: from eq. (17)'s accel, x3 = g_s3 and the wheel speed. */
void ebike_assist_init(ebike_assist *a, const ebike_config *cfg);
void ebike_assist_command(const ebike_assist *a, ebike_real accel_mps2, ebike_real g_s3_mps2,
                          ebike_real wheel_speed_mps, ebike_outputs *out);

#ifdef __cplusplus
}
#endif

#endif /* EBIKE_ESTIMATOR_H */
