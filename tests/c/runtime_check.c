/* runtime_check.c: the generated controller's promises, checked from C (tests/test_trust_boundary.py
 * builds it beside an export, with sanitizers where the compiler has them). Prints one line per
 * failed promise and exits 1 if any failed; "threads" races arccm_new/arccm_free in two threads. */
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "arccm_controller.h"

static int failed = 0;
#define EXPECT(cond, what)                                   \
    do {                                                     \
        if (!(cond)) {                                       \
            printf("FAILED: %s (line %d)\n", what, __LINE__); \
            failed = 1;                                      \
        }                                                    \
    } while (0)

static double x[ARCCM_N], xd[ARCCM_N], ud[ARCCM_M], u[ARCCM_M], th[ARCCM_P > 0 ? ARCCM_P : 1];

static int u_is_ud(void) {
    for (int j = 0; j < ARCCM_M; j++)
        if (!(u[j] == ud[j] || (isnan(u[j]) && isnan(ud[j])))) return 0;
    return 1;
}

static unsigned long long rng = 88172645463325252ULL;
static double uniform(void) { /* xorshift64, in [0, 1) */
    rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
    return (double)(rng >> 11) / 9007199254740992.0;
}

static void hostile(void) {
    arccm_ctx *c = arccm_new();
    double E;
    EXPECT(c != NULL, "a context");
    for (int i = 0; i < ARCCM_N; i++) x[i] = xd[i] = 0.0;
    for (int j = 0; j < ARCCM_M; j++) ud[j] = 0.25;
    for (int j = 0; j < ARCCM_P; j++) th[j] = 0.5;
    x[0] = NAN;
    EXPECT((arccm_control(c, x, xd, ud, th, u, &E) & ARCCM_NOT_FINITE) && u_is_ud() && isnan(E),
           "x NaN: ARCCM_NOT_FINITE, u = u_d, energy NaN");
    x[0] = INFINITY;
    EXPECT((arccm_control(c, x, xd, ud, th, u, &E) & ARCCM_NOT_FINITE) && u_is_ud(), "x inf");
    for (double big = 1e20; big < 1e300; big *= 1e40) { /* finite inputs whose result is not */
        x[0] = big;
        int st = arccm_control(c, x, xd, ud, th, u, &E);
        int finite = 1;
        for (int j = 0; j < ARCCM_M; j++) finite = finite && isfinite(u[j]);
        EXPECT(finite || u_is_ud(), "a huge x: u finite, or u = u_d");
        EXPECT(!(st & ARCCM_NOT_FINITE) || u_is_ud(), "ARCCM_NOT_FINITE means u = u_d");
        EXPECT(st & ARCCM_OUTSIDE, "a huge x is outside X");
    }
    x[0] = 0.0;
    ud[0] = NAN;
    EXPECT((arccm_control(c, x, xd, ud, th, u, &E) & ARCCM_NOT_FINITE) && u_is_ud(), "u_d NaN");
    ud[0] = 0.25;
    EXPECT(arccm_control(NULL, x, xd, ud, th, u, &E) == ARCCM_BAD_ARGUMENT && u_is_ud(),
           "NULL ctx: ARCCM_BAD_ARGUMENT, u = u_d");
    EXPECT(arccm_control(c, NULL, xd, ud, th, u, &E) == ARCCM_BAD_ARGUMENT, "NULL x");
    EXPECT(arccm_control(c, x, xd, ud, th, NULL, &E) == ARCCM_BAD_ARGUMENT, "NULL u");
    if (ARCCM_P > 0)
        EXPECT(arccm_control(c, x, xd, ud, NULL, u, &E) == ARCCM_BAD_ARGUMENT, "NULL theta");
    EXPECT(arccm_W(NULL, th, u) == ARCCM_BAD_ARGUMENT, "arccm_W(NULL x)");
    EXPECT(arccm_plant_rk4(x, ud, th, 0.01, NULL) == ARCCM_BAD_ARGUMENT, "plant NULL x_next");
    EXPECT(arccm_f_D(NULL, u, NULL) == ARCCM_BAD_ARGUMENT, "f_D NULL x");
    EXPECT(arccm_control(c, x, x, ud, th, u, &E) == 0 && E == 0.0 && u_is_ud(),
           "x = x_d: converged, E = 0, u = u_d");
    /* random points of X x X x Theta (X is [-1, 1]^n or larger for the metrics tested) */
    for (int k = 0; k < 300; k++) {
        for (int i = 0; i < ARCCM_N; i++) {
            xd[i] = 0.5 * (2 * uniform() - 1);
            x[i] = xd[i] + 0.1 * (2 * uniform() - 1);
        }
        for (int j = 0; j < ARCCM_P; j++) th[j] = uniform();
        int st = arccm_control(c, x, xd, ud, th, u, &E);
        EXPECT(!(st & (ARCCM_NOT_FINITE | ARCCM_FALLBACK)) && isfinite(E) && E > 0,
               "a random well-posed pair: a geodesic, finite u");
    }
    arccm_free(c);
    arccm_free(c); /* twice: ignored */
    arccm_free((arccm_ctx *)&failed); /* not from the pool: ignored */
    arccm_ctx *pool[ARCCM_POOL + 1];
    int got = 0;
    for (int k = 0; k <= ARCCM_POOL; k++) got += (pool[k] = arccm_new()) != NULL;
    EXPECT(got == ARCCM_POOL && pool[ARCCM_POOL] == NULL && arccm_pool() == ARCCM_POOL,
           "ARCCM_POOL contexts, then NULL");
    for (int k = 0; k < ARCCM_POOL; k++)
        for (int l = k + 1; l < ARCCM_POOL; l++) EXPECT(pool[k] != pool[l], "distinct contexts");
    for (int k = 0; k <= ARCCM_POOL; k++) arccm_free(pool[k]);
}

#ifdef ARCCM_ESTIMATOR
/* the exported estimator: its NULL and argument rules, theta_hat in Theta at every step */
static void estimator(void) {
    arccm_ctx *c = arccm_new();
    double lo[ARCCM_P > 0 ? ARCCM_P : 1], hi[ARCCM_P > 0 ? ARCCM_P : 1], keep[ARCCM_P > 0 ? ARCCM_P : 1];
    EXPECT(c != NULL, "a context");
    for (int i = 0; i < ARCCM_N; i++) x[i] = 0.1;
    for (int j = 0; j < ARCCM_M; j++) u[j] = 0.2;
    EXPECT(arccm_estimator_step(c, x, u, 0.01, th) == ARCCM_BAD_ARGUMENT, "step before begin");
    EXPECT(arccm_estimator_begin(NULL, x, th) == ARCCM_BAD_ARGUMENT, "begin(NULL ctx)");
    EXPECT(arccm_estimator_begin(c, NULL, th) == ARCCM_BAD_ARGUMENT, "begin(NULL x0)");
    x[0] = NAN;
    EXPECT(arccm_estimator_begin(c, x, th) == ARCCM_NOT_FINITE, "begin(x0 NaN)");
    x[0] = 0.1;
    EXPECT(arccm_estimator_begin(c, x, th) == 0, "begin");
    arccm_estimator_box(c, lo, hi);
    EXPECT(arccm_estimator_box(NULL, lo, hi) == ARCCM_BAD_ARGUMENT, "box(NULL)");
    EXPECT(arccm_estimator_rate(NULL, lo) == ARCCM_BAD_ARGUMENT, "rate(NULL)");
    for (int j = 0; j < ARCCM_P; j++) EXPECT(th[j] >= lo[j] && th[j] <= hi[j], "theta_hat(0) in Theta");
    EXPECT(arccm_estimator_step(c, x, u, 0.0, th) == ARCCM_BAD_ARGUMENT, "dt = 0");
    EXPECT(arccm_estimator_step(c, x, u, NAN, th) == ARCCM_BAD_ARGUMENT, "dt NaN");
    EXPECT(arccm_estimator_step(c, x, NULL, 0.01, th) == ARCCM_BAD_ARGUMENT, "NULL u");
    EXPECT(arccm_estimator_step(c, x, u, 0.01, NULL) == ARCCM_BAD_ARGUMENT || ARCCM_P == 0,
           "NULL theta_hat");
    for (int k = 0; k < 500; k++) { /* random measurements: theta_hat stays in Theta */
        for (int i = 0; i < ARCCM_N; i++) x[i] = 0.3 * (2 * uniform() - 1);
        for (int j = 0; j < ARCCM_M; j++) u[j] = 2 * uniform() - 1;
        int st = arccm_estimator_step(c, x, u, 0.01, th);
        EXPECT(!(st & (ARCCM_BAD_ARGUMENT | ARCCM_NOT_FINITE)), "a finite step");
        for (int j = 0; j < ARCCM_P; j++)
            EXPECT(isfinite(th[j]) && th[j] >= lo[j] && th[j] <= hi[j], "theta_hat in Theta");
    }
    for (int j = 0; j < ARCCM_P; j++) keep[j] = th[j];
    x[0] = NAN;
    EXPECT(arccm_estimator_step(c, x, u, 0.01, th) == ARCCM_NOT_FINITE, "x NaN: ARCCM_NOT_FINITE");
    for (int j = 0; j < ARCCM_P; j++) EXPECT(th[j] == keep[j], "x NaN: theta_hat kept");
    arccm_free(c);
}
#endif

/* two threads take and give back contexts; each publishes the one it holds and checks that
 * the other does not hold the same */
static arccm_ctx *volatile held[2];
static void *race(void *arg) {
    int me = *(int *)arg;
    for (int k = 0; k < 200000; k++) {
        arccm_ctx *c = arccm_new();
        if (!c) continue;
        __atomic_store_n(&held[me], c, __ATOMIC_SEQ_CST);
        if (__atomic_load_n(&held[1 - me], __ATOMIC_SEQ_CST) == c) {
            printf("FAILED: two threads hold one context\n");
            failed = 1;
        }
        __atomic_store_n(&held[me], NULL, __ATOMIC_SEQ_CST);
        arccm_free(c);
    }
    return NULL;
}

int main(int argc, char **argv) {
    if (argc > 1 && strcmp(argv[1], "threads") == 0) {
        pthread_t t[2];
        int id[2] = {0, 1};
        for (int i = 0; i < 2; i++) pthread_create(&t[i], NULL, race, &id[i]);
        for (int i = 0; i < 2; i++) pthread_join(t[i], NULL);
    } else if (argc > 1 && strcmp(argv[1], "bytes") == 0) {
        printf("%d\n", arccm_ctx_bytes());
        return 0;
    } else if (argc > 1 && strcmp(argv[1], "name") == 0) {
        fwrite(ARCCM_SYSTEM, 1, sizeof(ARCCM_SYSTEM) - 1, stdout);
        return 0;
    } else {
        hostile();
#ifdef ARCCM_ESTIMATOR
        estimator();
#endif
    }
    if (!failed) printf("ok\n");
    return failed;
}
