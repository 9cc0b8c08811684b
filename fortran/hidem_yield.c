/* The request to end a run's chunk early (hidem_step's sim_advance, Simulation.yield_chunk):
 * set by another thread (the live view's web server) while the core steps with the GIL
 * released, read once per step. Fortran has no atomic access outside coarrays, so the
 * flag is read and written through these two, atomically.
 */
int hidem_yield_take(int *flag)
{
    return __atomic_exchange_n(flag, 0, __ATOMIC_ACQ_REL);
}

int hidem_yield_peek(int *flag)
{
    return __atomic_load_n(flag, __ATOMIC_ACQUIRE);
}

void hidem_yield_set(int *flag)
{
    __atomic_store_n(flag, 1, __ATOMIC_RELEASE);
}
