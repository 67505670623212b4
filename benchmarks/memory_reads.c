/* Memory reads on this machine: a chain of dependent random reads (latency) and independent
 * random reads (how many lines the core keeps in flight), one 64-byte line each, over a buffer
 * of the given size. BENCHMARKS.md, "A paper-setting trial per scene": why fern's table lookups
 * cost what they do.
 *
 *     cc -O2 benchmarks/memory_reads.c -o /tmp/memory_reads && for mb in 1 8 32 83 256; do /tmp/memory_reads $mb; done
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    size_t megabytes = argc > 1 ? (size_t)atoi(argv[1]) : 83, lines = megabytes * 1024 * 1024 / 64;
    uint64_t *buffer = aligned_alloc(64, lines * 64);
    size_t *order = malloc(lines * sizeof *order);
    if (!buffer || !order) return 1;
    for (size_t i = 0; i < lines; i++) order[i] = i;
    srand(1);
    for (size_t i = lines - 1; i > 0; i--) {  /* a random cycle through every line */
        size_t j = ((size_t)rand() * RAND_MAX + rand()) % (i + 1), swap = order[i];
        order[i] = order[j], order[j] = swap;
    }
    for (size_t i = 0; i < lines; i++) buffer[order[i] * 8] = order[(i + 1) % lines] * 8, buffer[order[i] * 8 + 1] = 1;
    int steps = 2000000;
    size_t at = 0;
    double start = now();
    for (int i = 0; i < steps; i++) at = buffer[at];
    double chained = (now() - start) / steps * 1e9;
    uint64_t sum = 0;
    start = now();
    for (int i = 0; i < steps; i++) sum += buffer[order[i % lines] * 8 + 1];
    double independent = (now() - start) / steps * 1e9;
    printf("%zu MB: chained %.1f ns a line, independent %.1f ns a line (%zu %lu)\n", megabytes, chained, independent,
           at, (unsigned long)sum);
    return 0;
}
