/* The C library's allocator policy for a run's large arrays (C, beside hidem_errno.c).
 *
 * glibc raises its mmap threshold each time a large block is freed (up to 32 MiB), after
 * which blocks of a few MiB -- the transient cells, sort keys and buffers of a rebuild --
 * come from the heap and stay in the process when freed: measured 15 MiB more resident
 * memory after two rebuilds of 10^6 spheres (bench/division.py). Fixing the threshold at
 * glibc's default (128 KiB) keeps every large array mapped on its own, so a freed one goes
 * back to the system at once. Called when a simulation is created (hidem_handles for the
 * Python layer, hidem_main for the program); does nothing with other C libraries.
 */
#include <stdlib.h>
#if defined(__GLIBC__)
#include <malloc.h>
#endif

void hidem_malloc_policy(void)
{
#if defined(__GLIBC__)
    static int done = 0;
    if (!done) {
        mallopt(M_MMAP_THRESHOLD, 128 * 1024);
        mallopt(M_TRIM_THRESHOLD, 128 * 1024);
        done = 1;
    }
#endif
}
