/* examples/c/main.c: an exported arccm controller closing the loop in C, with nothing of
 * Python at run time: the spec's reference x_d(t), u_d(t) at the current estimate, the
 * geodesic feedback, the plant (one RK4 step per control interval, u held) and the exported
 * estimator, in the order arccm simulate runs them. Any metric whose spec has a [reference]
 * and a [simulation] scenario works; the Makefile exports the paper's example.
 *
 *   ./closed_loop [t_final]     one CSV row per control step on stdout, a summary on stderr
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "arccm_controller.h"

#if !defined(ARCCM_SIM_X0)
#error "export a metric whose spec has a [reference] (see the Makefile)"
#endif
#if defined(ARCCM_ESTIMATOR)
#define ESTIMATOR ARCCM_ESTIMATOR
#elif ARCCM_P == 0
#define ESTIMATOR "no" /* a plain CCM: no parameters, theta_hat is empty */
#else
#error "export the metric with an estimator (arccm export --estimator NAME)"
#endif

#define PN (ARCCM_P > 0 ? ARCCM_P : 1)

static void row(const double *v, int n) {
    for (int i = 0; i < n; i++) printf(",%.17g", v[i]);
}

int main(int argc, char **argv) {
    const double t_final = argc > 1 ? atof(argv[1]) : ARCCM_SIM_T_FINAL;
    const double h = 1.0 / ARCCM_SIM_RATE;
    const long steps = (long)(t_final * ARCCM_SIM_RATE + 0.5);
    double x[ARCCM_N] = ARCCM_SIM_X0, x_next[ARCCM_N], x_d[ARCCM_N];
    double theta[PN] = ARCCM_SIM_THETA_TRUE, z[] = ARCCM_SIM_Z0;
    double theta_hat[PN], theta_hat_dot[PN], u_d[ARCCM_M], u[ARCCM_M], tau[ARCCM_M];
    double energy = 0.0;
    long outside = 0, fallbacks = 0;
    if (!(t_final > 0)) {
        fprintf(stderr, "closed_loop: t_final must be a number > 0\n");
        return 2;
    }
    arccm_ctx *ctx = arccm_new();
    if (!ctx) {
        fprintf(stderr, "closed_loop: no context left in the pool\n");
        return 1;
    }
    theta_hat_dot[0] = theta_hat[0] = 0.0;
#if defined(ARCCM_ESTIMATOR)
    if (arccm_estimator_begin(ctx, x, theta_hat) != 0) {
        fprintf(stderr, "closed_loop: x(0) is not finite\n");
        return 1;
    }
#endif
    printf("t");
    for (int i = 0; i < ARCCM_N; i++) printf(",x%d", i + 1);
    for (int i = 0; i < ARCCM_N; i++) printf(",x%d_d", i + 1);
    for (int j = 0; j < ARCCM_M; j++) printf(",u%d", j + 1);
    for (int j = 0; j < ARCCM_P; j++) printf(",theta_hat%d", j + 1);
    printf(",E,status\n");
    for (long k = 0; k <= steps; k++) {
        const double t = k * h;
#if defined(ARCCM_ESTIMATOR)
        arccm_estimator_rate(ctx, theta_hat_dot);
#endif
        if (arccm_reference(t, z, theta_hat, theta_hat_dot, x_d, u_d) != 0) {
            fprintf(stderr, "closed_loop: the reference failed at t = %g s\n", t);
            return 1;
        }
        int status = arccm_control(ctx, x, x_d, u_d, theta_hat, u, &energy);
        /* the plant's input (u itself unless B depends on x: then u is v = G(x) tau) */
        status |= arccm_input(x, u, tau);
        printf("%.17g", t);
        row(x, ARCCM_N);
        row(x_d, ARCCM_N);
        row(tau, ARCCM_M);
        row(theta_hat, ARCCM_P);
        printf(",%.17g,%d\n", energy, status);
        if (status & (ARCCM_NOT_FINITE | ARCCM_BAD_ARGUMENT)) {
            fprintf(stderr, "closed_loop: the control failed at t = %g s (status %d)\n", t, status);
            return 1;
        }
        outside += (status & ARCCM_OUTSIDE) != 0;
        fallbacks += (status & ARCCM_FALLBACK) != 0;
        if (k == steps) break;
        if (arccm_plant_rk4(x, tau, theta, h, x_next) != 0) {
            fprintf(stderr, "closed_loop: the plant diverged at t = %g s\n", t);
            return 1;
        }
        for (int i = 0; i < ARCCM_N; i++) x[i] = x_next[i];
        arccm_reference_rk4(t, h, theta_hat, z);
#if defined(ARCCM_ESTIMATOR)
        arccm_estimator_step(ctx, x, u, h, theta_hat); /* x measured at t + h */
#endif
    }
    double err = 0.0;
    for (int j = 0; j < ARCCM_P; j++) err += (theta_hat[j] - theta[j]) * (theta_hat[j] - theta[j]);
    fprintf(stderr,
            "closed_loop: %s, %s estimator, %g s at %g Hz: final E = %.4g, final |theta_hat - "
            "theta| = %.4g, %ld step(s) outside X x Theta, %ld geodesic fallback(s)\n",
            ARCCM_SYSTEM, ESTIMATOR, t_final, (double)ARCCM_SIM_RATE, energy, sqrt(err),
            outside, fallbacks);
    arccm_free(ctx);
    return 0;
}
