/* The exported parameter estimator, appended after runtime.c when the export has one: the
 * same steps as arccm.online.estimators (Frozen, Schedule, Gradient, SetMembership), with the
 * constants c_estimator.py takes from the Python estimator the same run would build.
 * Not compiled alone. */
#define EST_FILTERS (2 * N + N * PP)

#if EST_KIND == EST_SCHEDULE
/* theta_hat(t) and its rate: the start before T0, linear to the target on [T0, T1] */
static void schedule_at(double t, double *th, double *rate) {
    for (int j = 0; j < P; j++) {
        double r = (EST_TARGET[j] - EST_THETA0[j]) / (EST_T1 - EST_T0);
        if (t < EST_T0) {
            th[j] = EST_THETA0[j];
            rate[j] = 0.0;
        } else if (t >= EST_T1) {
            th[j] = EST_TARGET[j];
            rate[j] = 0.0;
        } else {
            th[j] = EST_THETA0[j] + r * (t - EST_T0);
            rate[j] = r;
        }
    }
}
#endif

#if EST_KIND == EST_GRADIENT || EST_KIND == EST_SET_MEMBERSHIP
static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* the filters take in the interval's data: x_f, q, Phi <- a (x_f, q, Phi) + (1 - a) (x, f + B u,
 * D) at the previous measurement, a = exp(-dt / tau) */
static void advance(est_t *e, const double *u, double a) {
    double d[EST_FILTERS], f[N], D[N * PP];
    arccm_f_D(e->xprev, f, D);
    for (int i = 0; i < N; i++) {
        double bu = 0.0;
        for (int j = 0; j < M; j++) bu += BMAT[i * M + j] * u[j];
        d[i] = e->xprev[i];
        d[N + i] = f[i] + bu;
    }
    for (int k = 0; k < N * P; k++) d[2 * N + k] = D[k];
    for (int k = 0; k < EST_FILTERS; k++) {
        e->filt[k] *= a;
        e->filt[k] += (1.0 - a) * d[k];
    }
}

/* the rate scaled to the declared bound over the metric's parameters, the next theta_hat
 * projected onto Theta, and the rate actually applied over the next interval */
static void announce(est_t *e, double *rate, double dt, const double *x) {
    double used = 0.0;
    int any = 0;
    for (int j = 0; j < P; j++)
        if (EST_METRIC[j]) {
            used += fabs(rate[j]);
            any = 1;
        }
    if (any && used > EST_RATE)
        for (int j = 0; j < P; j++) if (EST_METRIC[j]) rate[j] *= EST_RATE / used;
    for (int j = 0; j < P; j++) {
        e->next[j] = clip(e->theta[j] + dt * rate[j], TH_LO[j], TH_HI[j]);
        e->rate[j] = (e->next[j] - e->theta[j]) / dt;
    }
    for (int i = 0; i < N; i++) e->xprev[i] = x[i];
}
#endif

#if EST_KIND == EST_SET_MEMBERSHIP
/* interval propagation of |z_i - Phi_i theta| <= eta_i on the box, row by row; an empty
 * result (the noise bound violated) keeps the box and returns 1 */
static int shrink(est_t *e, const double *Phi, const double *z, const double *eta) {
    double lo[PP], hi[PP];
    memcpy(lo, e->set_lo, sizeof lo);
    memcpy(hi, e->set_hi, sizeof hi);
    for (int i = 0; i < N; i++) {
        const double *row = Phi + i * P;
        for (int j = 0; j < P; j++) {
            if (!(fabs(row[j]) > 1e-12)) continue;
            double smin = 0.0, smax = 0.0;
            for (int l = 0; l < P; l++) {
                if (l == j) continue;
                double a = row[l] * lo[l], b = row[l] * hi[l];
                smin += a < b ? a : b;
                smax += a > b ? a : b;
            }
            double a = (z[i] - eta[i] - smax) / row[j], b = (z[i] + eta[i] - smin) / row[j];
            double low = a < b ? a : b, high = a > b ? a : b;
            if (low > lo[j]) lo[j] = low;
            if (high < hi[j]) hi[j] = high;
        }
    }
    for (int j = 0; j < P; j++) if (lo[j] > hi[j]) return 1;
    memcpy(e->set_lo, lo, sizeof lo);
    memcpy(e->set_hi, hi, sizeof hi);
    return 0;
}

/* the errors of the filtered regression: sampling (|xdot| <= vmax + |B u|) and noise */
static void set_step(est_t *e, const double *x, const double *u, double dt, double a,
                     double *rate) {
    double V[N], z[N], eta[N];
    const double *xf = e->filt, *q = e->filt + N, *Phi = e->filt + 2 * N, b = 1.0 - a;
    for (int i = 0; i < N; i++) {
        double bu = 0.0;
        for (int j = 0; j < M; j++) bu += BMAT[i * M + j] * u[j];
        V[i] = EST_VMAX[i] + fabs(bu);
    }
    for (int i = 0; i < N; i++) {
        double lv = 0.0;
        for (int l = 0; l < N; l++) lv += EST_LF[i * N + l] * V[l];
        e->e_xf[i] = a * e->e_xf[i] + b * dt * V[i];
        e->e_q[i] = a * e->e_q[i] + b * dt * lv;
        for (int j = 0; j < P; j++) {
            double dv = 0.0;
            for (int l = 0; l < N; l++) dv += EST_LD[(i * P + j) * N + l] * V[l];
            e->e_Phi[i * P + j] = a * e->e_Phi[i * P + j] + b * dt * dv;
        }
    }
    for (int i = 0; i < N; i++) {
        if (EST_NOISE_BOUND > 0) {
            eta[i] = EST_NOISE_BOUND;
        } else {
            double lf = 0.0, ep = 0.0;
            for (int l = 0; l < N; l++) lf += EST_LF[i * N + l];
            double ez = 2 * EST_NOISE / EST_TAU + e->e_xf[i] / EST_TAU + e->e_q[i] + lf * EST_NOISE;
            for (int j = 0; j < P; j++) {
                double ld = 0.0;
                for (int l = 0; l < N; l++) ld += EST_LD[(i * P + j) * N + l];
                ep += (e->e_Phi[i * P + j] + ld * EST_NOISE) * EST_THMAX[j];
            }
            eta[i] = ez + ep + EST_WMAX[i];
        }
        z[i] = (x[i] - xf[i]) / EST_TAU - q[i];
    }
    if (shrink(e, Phi, z, eta)) e->empty = 1;
    for (int j = 0; j < P; j++) rate[j] = (0.5 * (e->set_lo[j] + e->set_hi[j]) - e->theta[j]) / dt;
}
#endif

int arccm_estimator_begin(arccm_ctx *ctx, const double *x0, double *theta_hat) {
    if (!ctx || !x0 || (P > 0 && !theta_hat)) return ARCCM_BAD_ARGUMENT;
    for (int i = 0; i < N; i++) if (!isfinite(x0[i])) return ARCCM_NOT_FINITE;
    est_t *e = &ctx->est;
    memset(e, 0, sizeof *e);
    e->begun = 1;
    for (int j = 0; j < P; j++) {
        e->theta[j] = e->next[j] = EST_THETA0[j];
        e->set_lo[j] = TH_LO[j];
        e->set_hi[j] = TH_HI[j];
    }
    for (int i = 0; i < N; i++) e->xprev[i] = e->filt[i] = x0[i];
#if EST_KIND == EST_SCHEDULE
    schedule_at(0.0, e->theta, e->rate);
#endif
    for (int j = 0; j < P; j++) theta_hat[j] = e->theta[j];
    return 0;
}

int arccm_estimator_step(arccm_ctx *ctx, const double *x, const double *u, double dt,
                         double *theta_hat) {
    if (!ctx || !x || !u || (P > 0 && !theta_hat) || !ctx->est.begun || !(dt > 0) ||
        !isfinite(dt))
        return ARCCM_BAD_ARGUMENT;
    est_t *e = &ctx->est;
    int status = 0;
    for (int i = 0; i < N; i++) if (!isfinite(x[i])) status = ARCCM_NOT_FINITE;
    for (int j = 0; j < M; j++) if (!isfinite(u[j])) status = ARCCM_NOT_FINITE;
    if (!status) {
#if EST_KIND == EST_SCHEDULE
        e->t += dt;
        schedule_at(e->t, e->theta, e->rate);
#elif EST_KIND == EST_GRADIENT || EST_KIND == EST_SET_MEMBERSHIP
        double a = exp(-dt / EST_TAU), rate[PP];
        memcpy(e->theta, e->next, sizeof e->theta); /* theta_hat moves as announced */
        advance(e, u, a);
#if EST_KIND == EST_GRADIENT
        const double *xf = e->filt, *q = e->filt + N, *Phi = e->filt + 2 * N;
        double err[N], phi2 = 0.0;
        for (int i = 0; i < N; i++) {
            double s = 0.0;
            for (int j = 0; j < P; j++) s += Phi[i * P + j] * e->theta[j];
            err[i] = s - (x[i] - xf[i]) / EST_TAU + q[i];
        }
        for (int k = 0; k < N * P; k++) phi2 += Phi[k] * Phi[k];
        for (int j = 0; j < P; j++) {
            double s = 0.0;
            for (int i = 0; i < N; i++) s += err[i] * Phi[i * P + j];
            rate[j] = (-EST_GAIN / (1.0 + phi2)) * s;
        }
#else
        set_step(e, x, u, dt, a, rate);
#endif
        announce(e, rate, dt, x);
#endif
    }
    for (int j = 0; j < P; j++) theta_hat[j] = e->theta[j];
#if EST_KIND == EST_SET_MEMBERSHIP
    if (e->empty) status |= ARCCM_INCONSISTENT;
#endif
    return status;
}

int arccm_estimator_rate(const arccm_ctx *ctx, double *theta_hat_dot) {
    if (!ctx || (P > 0 && !theta_hat_dot)) return ARCCM_BAD_ARGUMENT;
    for (int j = 0; j < P; j++) theta_hat_dot[j] = ctx->est.rate[j];
    return 0;
}

int arccm_estimator_box(const arccm_ctx *ctx, double *lo, double *hi) {
    if (!ctx || (P > 0 && (!lo || !hi))) return ARCCM_BAD_ARGUMENT;
    for (int j = 0; j < P; j++) {
        lo[j] = ctx->est.set_lo[j];
        hi[j] = ctx->est.set_hi[j];
    }
    return 0;
}
