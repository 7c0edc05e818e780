/*
 * busywait.c: the C anchor of scripts/bench_loop.py, the wait strategy of our fixed-rate clock in C.
 *
 * It does what src/puncture_rt/run/clocks/fixed_rate.py (FixedRateClock.run, overrun =
 * "skip") and run/clocks/rt_setup.py do, step for step, so that a missed-period ratio
 * compares the language and not the strategy:
 *
 * - the clock: CLOCK_MONOTONIC (Python's time.monotonic_ns);
 * - absolute deadlines t0 + k*period, t0 = 1 ms after the start (start_delay_ns);
 * - the wait: when more than busy_wait_ns remain, sleep until busy_wait_ns before the
 *   deadline (clock_nanosleep TIMER_ABSTIME on CLOCK_MONOTONIC: what Python 3.11's
 *   time.sleep does), then spin on the clock until the deadline;
 * - the busy/sleep split: --busy-wait-ns (loop.busy_wait_ns, 150 us by default); under
 *   SCHED_FIFO with RT throttling on (sched_rt_runtime_us >= 0) at most half a period
 *   (rt_setup.spin_budget_ns);
 * - skip: a tick that wakes one or more whole periods late skips the passed deadlines,
 *   counts them as missed, and runs as the latest passed deadline;
 * - the setup: pin to --cpu, then SCHED_FIFO at --priority if --policy fifo (SCHED_OTHER
 *   is left alone with --policy other: loop.scheduler), then mlockall; each reported.
 *
 * Each tick may spin a fixed compute time (--work-ns), the loop body's cost (bench_loop
 * passes our tick's measured median); 0 is pure timing. Prints one JSON object.
 *
 *   cc -O2 -o busywait scripts/busywait.c   (scripts/bench_loop.py builds it itself)
 *   ./busywait --rate 10000 --duration 5 --cpu 1 --policy other
 */
#define _GNU_SOURCE
#include <errno.h>
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void sleep_until_ns(int64_t t) {
    struct timespec ts = {.tv_sec = t / 1000000000LL, .tv_nsec = t % 1000000000LL};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) { }
}

static long rt_runtime_us(void) {
    FILE *f = fopen("/proc/sys/kernel/sched_rt_runtime_us", "r");
    long v = -2;  /* unknown */
    if (f) {
        if (fscanf(f, "%ld", &v) != 1) v = -2;
        fclose(f);
    }
    return v;
}

static int cmp_i64(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

static double pct_us(const int64_t *sorted, int64_t n, double q) {
    if (n <= 0) return -1.0;
    int64_t i = (int64_t)(q * (double)(n - 1) + 0.5);
    if (i >= n) i = n - 1;
    return (double)sorted[i] / 1e3;
}

int main(int argc, char **argv) {
    double rate_hz = 10000.0, duration_s = 5.0;
    int cpu = -1, priority = 80, fifo_asked = 1;
    int64_t work_ns = 0, busy_wait_ns = 150000;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!v) { fprintf(stderr, "busywait: %s needs a value\n", a); return 2; }
        if (!strcmp(a, "--rate")) rate_hz = atof(v);
        else if (!strcmp(a, "--duration")) duration_s = atof(v);
        else if (!strcmp(a, "--cpu")) cpu = atoi(v);
        else if (!strcmp(a, "--priority")) priority = atoi(v);
        else if (!strcmp(a, "--work-ns")) work_ns = atoll(v);
        else if (!strcmp(a, "--busy-wait-ns")) busy_wait_ns = atoll(v);
        else if (!strcmp(a, "--policy")) {
            if (!strcmp(v, "fifo")) fifo_asked = 1;
            else if (!strcmp(v, "other")) fifo_asked = 0;
            else { fprintf(stderr, "busywait: --policy is fifo or other, got %s\n", v); return 2; }
        }
        else { fprintf(stderr, "busywait: unknown option %s\n", a); return 2; }
        i++;
    }
    if (!(rate_hz > 0) || !(duration_s > 0) || work_ns < 0 || busy_wait_ns < 0) {
        fprintf(stderr, "busywait: --rate and --duration must be > 0, --work-ns and --busy-wait-ns >= 0\n");
        return 2;
    }
    const int64_t period = (int64_t)(1e9 / rate_hz + 0.5);
    const int64_t n_deadlines = (int64_t)(duration_s * rate_hz + 0.5);

    char aff[96] = "not asked", fifo[96] = "not asked", lock[96] = "not asked";
    int aff_ok = 0, fifo_ok = 0, lock_ok = 0;
    if (cpu >= 0) {  /* rt_setup's order: affinity, SCHED_FIFO, mlockall */
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        aff_ok = sched_setaffinity(0, sizeof set, &set) == 0;
        snprintf(aff, sizeof aff, "%s", aff_ok ? "ok" : strerror(errno));
    }
    if (fifo_asked) {
        struct sched_param sp = {.sched_priority = priority};
        fifo_ok = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
        snprintf(fifo, sizeof fifo, "%s", fifo_ok ? "ok" : strerror(errno));
    }
    lock_ok = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
    snprintf(lock, sizeof lock, "%s", lock_ok ? "ok" : strerror(errno));
    const long rt_us = rt_runtime_us();
    int64_t busy = busy_wait_ns;  /* rt_setup.spin_budget_ns */
    if (fifo_ok && rt_us >= 0 && busy > period / 2) busy = period / 2;

    int64_t *lat = calloc((size_t)(n_deadlines + 1), sizeof *lat);
    if (!lat) { fprintf(stderr, "busywait: out of memory\n"); return 1; }
    for (int64_t i = 0; i <= n_deadlines; i++) lat[i] = 0;  /* touch every page before the loop */

    int64_t ticks = 0, missed = 0, late_ticks = 0, max_late = 0, sleeps = 0, max_run = 0;
    const int64_t t0 = now_ns() + 1000000;  /* FixedRateClock.run's start_delay_ns */
    int64_t k = 0;
    while (k < n_deadlines) {
        const int64_t deadline = t0 + k * period;
        int64_t now = now_ns();
        if (deadline - now > busy) {
            sleep_until_ns(deadline - busy);
            sleeps++;
            now = now_ns();
        }
        while (now < deadline) now = now_ns();
        int64_t late = now - deadline;
        if (late >= period) {
            late_ticks++;
            int64_t skip = late / period;
            if (k + skip >= n_deadlines) skip = n_deadlines - 1 - k;  /* the run ends at its last deadline */
            missed += skip;
            if (skip > max_run) max_run = skip;
            k += skip;
            late -= skip * period;
        }
        if (late > max_late) max_late = late;
        lat[ticks++] = late;
        if (work_ns > 0) {
            const int64_t until = now_ns() + work_ns;
            while (now_ns() < until) { }
        }
        k++;
    }
    const int64_t wall = now_ns() - t0;
    qsort(lat, (size_t)ticks, sizeof *lat, cmp_i64);
    printf("{\"rate_hz\": %.1f, \"period_ns\": %lld, \"duration_s\": %.6f, \"deadlines\": %lld, "
           "\"ticks\": %lld, \"missed_periods\": %lld, \"late_ticks\": %lld, \"max_consecutive_missed\": %lld, "
           "\"missed_fraction\": %.9g, "
           "\"lateness_p50_us\": %.3f, \"lateness_p99_us\": %.3f, \"lateness_p999_us\": %.3f, "
           "\"lateness_max_us\": %.3f, \"work_ns\": %lld, \"busy_wait_ns\": %lld, \"sleeps\": %lld, "
           "\"wall_s\": %.6f, \"policy\": \"%s\", \"sched_rt_runtime_us\": %ld, "
           "\"cpu\": %d, \"affinity\": \"%s\", \"sched_fifo\": \"%s\", \"mlockall\": \"%s\", "
           "\"affinity_ok\": %s, \"sched_fifo_ok\": %s, \"mlockall_ok\": %s}\n",
           rate_hz, (long long)period, duration_s, (long long)n_deadlines, (long long)ticks, (long long)missed,
           (long long)late_ticks, (long long)max_run,
           (double)missed / (double)(ticks + missed > 0 ? ticks + missed : 1),
           pct_us(lat, ticks, 0.5), pct_us(lat, ticks, 0.99), pct_us(lat, ticks, 0.999), (double)max_late / 1e3,
           (long long)work_ns, (long long)busy, (long long)sleeps, (double)wall / 1e9,
           fifo_asked ? "fifo" : "other", rt_us, cpu, aff, fifo, lock,
           aff_ok ? "true" : "false", fifo_ok ? "true" : "false", lock_ok ? "true" : "false");
    free(lat);
    return 0;
}
