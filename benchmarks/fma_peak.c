/* This core's peak of 8-wide float multiply-adds (AVX2 FMA), for setting the colour MLP's time
 * against it (BENCHMARKS.md, "A paper-setting trial per scene"): ten independent chains, enough
 * to cover the instruction's latency on two pipes.
 *
 *     cc -O3 -mavx2 -mfma benchmarks/fma_peak.c -o /tmp/fma_peak && /tmp/fma_peak
 */
#include <immintrin.h>
#include <stdio.h>
#include <time.h>

#define CHAINS 10
#define STEPS 100000000L

int main(void) {
    __m256 chain[CHAINS], x = _mm256_set1_ps(0.999f), y = _mm256_set1_ps(0.001f);
    for (int k = 0; k < CHAINS; k++) chain[k] = _mm256_set1_ps(k * 0.1f);
    struct timespec start, end;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &start);
    for (long i = 0; i < STEPS; i++)
        for (int k = 0; k < CHAINS; k++) chain[k] = _mm256_fmadd_ps(chain[k], x, y);
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &end);
    double seconds = (end.tv_sec - start.tv_sec) + (end.tv_nsec - start.tv_nsec) * 1e-9;
    float sum = 0.0f;
    for (int k = 0; k < CHAINS; k++) sum += chain[k][0];
    printf("%.2f G 8-wide FMAs a second on one thread (checksum %g)\n", STEPS * CHAINS / seconds / 1e9, sum);
    return 0;
}
