/*
 * check.c - replay input.csv through the C kit and compare with expected.csv.
 *
 *     cc -std=c99 -O2 -I.. check.c ../ebike_estimator.c ../ebike_improved.c ../ebike_wire.c \
 *         -lm -o check                      (add -DEBIKE_USE_DOUBLE for the double build)
 *     ./check input.csv expected.csv        the paper's observer
 *     ./check input.csv expected_improved.csv calibration.csv     the improved estimator
 *
 * input.csv holds SENSOR frames field by field (a minute of the shipped paper
 * ride); each is converted with ebike_wire_sample (default mount) and stepped
 * through ebike_observer_step with the default configuration at 100 Hz, as a
 * device would. expected.csv holds the Python observer's outputs for some of
 * those rows. With a third file, the rows go through ebike_improved_step
 * instead, initialised with the calibration that file holds (what the Python
 * improved estimator had learnt before the window: state, gyro bias, rotation,
 * sample counts). Prints the largest difference per quantity; exit status 0 when
 * all are within the tolerance of this build (float or double), 1 otherwise,
 * 2 on a file error. On a target, feed the same rows through semihosting or
 * paste them into a const table.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ebike_estimator.h"
#include "ebike_improved.h"
#include "ebike_wire.h"

#define N_CHECKED 10

static const char *const names[N_CHECKED] = {
    "g_s1", "g_s2", "g_s3", "a_lpf", "v", "roll_rad", "pitch_rad", "yaw_rate_radps",
    "accel_mps2", "motor_force_N",
};

/* float32: what rounding in the state and its modal coordinates costs over a minute
 * (docs/firmware.md, "float32"); double: agreement with the Python to rounding. */
static const double tol_float[N_CHECKED] = {1e-4, 1e-4, 1e-4, 1e-4, 5e-5,
                                            5e-6, 5e-6, 5e-6, 1e-4, 2e-3};
/* the improved estimator in float: its slow poles (0.5 rad/s) hold the rounding longer */
static const double tol_float_improved[N_CHECKED] = {5e-4, 1e-4, 1e-4, 1e-4, 1e-4,
                                                     5e-6, 5e-6, 5e-6, 2e-4, 5e-3};
#define TOL_DOUBLE 1e-9

static int read_fields(FILE *f, double *v, int n)
{
    char line[512];
    char *p, *end;
    int i;
    if (fgets(line, sizeof line, f) == NULL) {
        return 0;
    }
    p = line;
    for (i = 0; i < n; i++) {
        v[i] = strtod(p, &end);
        if (end == p) {
            return -1;
        }
        p = end;
        if (*p == ',') {
            p++;
        }
    }
    return 1;
}

int main(int argc, char **argv)
{
    const char *in_path = argc > 1 ? argv[1] : "input.csv";
    const char *exp_path = argc > 2 ? argv[2] : "expected.csv";
    const char *cal_path = argc > 3 ? argv[3] : NULL;
    FILE *fin = fopen(in_path, "r");
    FILE *fexp = fopen(exp_path, "r");
    char header[512];
    static ebike_observer obs;
    static ebike_improved imp;
    ebike_config cfg;
    ebike_mount mount;
    double row[12], want[13], worst[N_CHECKED] = {0};
    long index = 0, compared = 0, restarts_wrong = 0;
    int have_want, failed = 0, i;
    const int is_double = sizeof(ebike_real) == sizeof(double);

    if (fin == NULL || fexp == NULL || fgets(header, sizeof header, fin) == NULL ||
        fgets(header, sizeof header, fexp) == NULL) {
        fprintf(stderr, "check: cannot read %s and %s\n", in_path, exp_path);
        return 2;
    }
    ebike_config_default(&cfg);
    if (ebike_observer_init(&obs, &cfg) != EBIKE_OK) {
        fprintf(stderr, "check: ebike_observer_init failed\n");
        return 2;
    }
    if (cal_path != NULL) {
        FILE *fcal = fopen(cal_path, "r");
        double c[15];
        ebike_improved_config icfg;
        ebike_calibration cal;
        memset(&cal, 0, sizeof cal);
        if (fcal == NULL || fgets(header, sizeof header, fcal) == NULL ||
            read_fields(fcal, c, 15) != 1) {
            fprintf(stderr, "check: cannot read %s\n", cal_path);
            return 2;
        }
        fclose(fcal);
        cal.state = (uint8_t)c[0];
        for (i = 0; i < 3; i++) {
            cal.gyro_bias_radps[i] = (ebike_real)c[1 + i];
        }
        for (i = 0; i < 9; i++) {
            cal.rotation[i] = (ebike_real)c[4 + i];
        }
        cal.bias_samples = (uint32_t)c[13];
        cal.level_samples = (uint32_t)c[14];
        ebike_improved_config_default(&icfg);
        if (ebike_improved_init(&imp, &cfg, &icfg, &cal) != EBIKE_OK) {
            fprintf(stderr, "check: ebike_improved_init refused %s\n", cal_path);
            return 2;
        }
    }
    ebike_mount_default(&mount);
    have_want = read_fields(fexp, want, 13);
    while (read_fields(fin, row, 12) == 1) {
        ebike_sensor_msg msg;
        ebike_sample s;
        ebike_outputs out;
        for (i = 0; i < 3; i++) {
            msg.acc[i] = (int16_t)row[1 + i];
            msg.gyr[i] = (int16_t)row[4 + i];
        }
        msg.wheel_speed_mm_s = (uint16_t)row[7];
        msg.wheel_ticks = (uint16_t)row[8];
        msg.motor_force_dN = (int16_t)row[9];
        msg.ranges = (uint8_t)row[10];
        msg.status = (uint8_t)row[11];
        if (ebike_wire_sample(&msg, (uint32_t)row[0], &mount, &s) != 0) {
            fprintf(stderr, "check: row %ld has the reserved gyro code\n", index);
            return 2;
        }
        if (cal_path != NULL) {
            ebike_improved_step(&imp, &s, &out);
        } else {
            ebike_observer_step(&obs, &s, &out);
        }
        if (have_want == 1 && (long)want[0] == index) {
            const double got[N_CHECKED] = {
                out.g_s[0], out.g_s[1], out.g_s[2], out.a_lpf, out.v, out.roll_rad,
                out.pitch_rad, out.yaw_rate_radps, out.accel_mps2, out.motor_force_N,
            };
            if ((double)out.restart != want[2]) {
                restarts_wrong++;
            }
            for (i = 0; i < N_CHECKED; i++) {
                double d = got[i] - want[3 + i];
                d = d < 0 ? -d : d;
                if (d > worst[i] || d != d) {
                    worst[i] = d;
                }
            }
            compared++;
            have_want = read_fields(fexp, want, 13);
        }
        index++;
    }
    fclose(fin);
    fclose(fexp);
    printf("%s build, %s: %ld samples, %ld compared\n", is_double ? "double" : "float",
           cal_path != NULL ? "improved estimator" : "paper observer", index, compared);
    for (i = 0; i < N_CHECKED; i++) {
        double tol = is_double ? TOL_DOUBLE : cal_path != NULL ? tol_float_improved[i] : tol_float[i];
        int bad = !(worst[i] <= tol);
        failed |= bad;
        printf("  %-15s max |C - Python| = %.3g (tolerance %.3g)%s\n", names[i], worst[i], tol,
               bad ? "  FAIL" : "");
    }
    if (restarts_wrong || compared == 0 || have_want == 1) {
        printf("  restart flags wrong: %ld; expected rows left unmatched: %s\n", restarts_wrong,
               have_want == 1 ? "yes" : "no");
        failed = 1;
    }
    printf("%s\n", failed ? "FAIL" : "PASS");
    return failed ? 1 : 0;
}
