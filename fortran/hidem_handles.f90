!> The table of live simulations behind the integer handles of the Python wrapper.
module hidem_handles
    use hidem_simulation, only: sim_type, sim_reset, hidem_malloc_policy
    use hidem_errors, only: error_type, raise, err_state
    implicit none
    private

    public :: handle_new, handle_get, handle_free

    type :: sim_slot_type
        type(sim_type), pointer :: s => null()
    end type sim_slot_type

    type(sim_slot_type), allocatable, save :: table(:)

contains

    !> A new simulation; h is its handle (>= 1).
    subroutine handle_new(h)
        integer, intent(out) :: h
        type(sim_slot_type), allocatable :: tmp(:)
        integer :: k
        call hidem_malloc_policy()
        if (.not. allocated(table)) allocate(table(16))
        do k = 1, size(table)
            if (.not. associated(table(k)%s)) then
                allocate(table(k)%s)
                h = k
                return
            end if
        end do
        allocate(tmp(2 * size(table)))
        do k = 1, size(table)
            tmp(k)%s => table(k)%s
        end do
        call move_alloc(tmp, table)
        h = size(table) / 2 + 1
        allocate(table(h)%s)
    end subroutine handle_new

    !> The simulation of handle h, or an error.
    subroutine handle_get(h, sim, err)
        integer, intent(in) :: h
        type(sim_type), pointer, intent(out) :: sim
        type(error_type), intent(inout) :: err
        sim => null()
        if (allocated(table)) then
            if (h >= 1 .and. h <= size(table)) sim => table(h)%s
        end if
        if (.not. associated(sim)) call raise(err, err_state, 'no such simulation (closed?)')
    end subroutine handle_get

    !> Free the simulation of handle h.
    subroutine handle_free(h)
        integer, intent(in) :: h
        if (.not. allocated(table)) return
        if (h < 1 .or. h > size(table)) return
        if (associated(table(h)%s)) then
            call sim_reset(table(h)%s)
            deallocate(table(h)%s)
        end if
        table(h)%s => null()
    end subroutine handle_free
end module hidem_handles
