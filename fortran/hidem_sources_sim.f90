!> The driven regions of hidem_sources on a whole simulation: the calls the step, the
!! contract, the program and the checkpoint make (one call each in those shared files).
module hidem_sources_sim
    use hidem_kinds, only: dp, i4
    use hidem_errors, only: error_type, raise, err_input
    use hidem_sources, only: driven_add, driven_set_velocity, driven_update, n_geo, &
        sources_sizes, sources_pack, sources_unpack
    use hidem_state, only: sim_type, e_driven
    implicit none
    private

    public :: sim_drive, sim_add_driven, sim_set_driven_velocity, sim_driven_info
    public :: sim_sources_section, sim_sources_restore

contains

    !> Update the driven particles and book the energy of those that entered or left a
    !! region (hidem_sources' driven_update; half: between the force phase and the second
    !! half kick, else at the start of a run). Nothing to do without regions.
    subroutine sim_drive(sim, half, err)
        type(sim_type), intent(inout) :: sim
        logical, intent(in) :: half
        type(error_type), intent(inout) :: err
        real(dp) :: ework
        call driven_update(sim%src, sim%p, sim%bf, sim%dt, sim%skin, sim%rotation, &
            sim%nrebuild, half, ework, err)
        if (err%code == 0) sim%acc(e_driven) = sim%acc(e_driven) + ework
    end subroutine sim_drive

    !> Add a driven region (hidem_sources' driven_add); k: its index (1-based).
    subroutine sim_add_driven(sim, shape, g, mode, vel, speed, vc, edge, k, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: shape, mode
        real(dp), intent(in) :: g(n_geo), vel(3), speed, vc(3), edge
        integer, intent(out) :: k
        type(error_type), intent(inout) :: err
        call driven_add(sim%src, shape, g, mode, vel, speed, vc, edge, k, err)
    end subroutine sim_add_driven

    !> A new field for driven region k, in effect from the start of the next run.
    subroutine sim_set_driven_velocity(sim, k, mode, vel, speed, vc, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: k, mode
        real(dp), intent(in) :: vel(3), speed, vc(3)
        type(error_type), intent(inout) :: err
        call driven_set_velocity(sim%src, k, mode, vel, speed, vc, err)
    end subroutine sim_set_driven_velocity

    !> Driven region k as stored: shape, geometry, field, edge; nd: the number of regions
    !! (k out of range: only nd is set).
    subroutine sim_driven_info(sim, k, nd, shape, g, mode, vel, speed, vc, edge)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: k
        integer, intent(out) :: nd, shape, mode
        real(dp), intent(out) :: g(n_geo), vel(3), speed, vc(3), edge
        nd = sim%src%nd
        shape = 0; mode = 0; g = 0; vel = 0; speed = 0; vc = 0; edge = 0
        if (k < 1 .or. k > nd) return
        shape = sim%src%d(k)%shape
        mode = sim%src%d(k)%mode
        g = sim%src%d(k)%g
        vel = sim%src%d(k)%vel
        speed = sim%src%d(k)%speed
        vc = sim%src%d(k)%vc
        edge = sim%src%d(k)%edge
    end subroutine sim_driven_info

    !> The checkpoint section of the regions (present when iset(13) bit 12 is set).
    subroutine sim_sources_section(sim, ints, reals)
        type(sim_type), intent(in) :: sim
        integer(i4), allocatable, intent(out) :: ints(:)
        real(dp), allocatable, intent(out) :: reals(:)
        integer :: ni, nr
        call sources_sizes(sim%src, ni, nr)
        allocate(ints(ni), reals(nr))
        call sources_pack(sim%src, sim%acc(e_driven), ints, reals)
    end subroutine sim_sources_section

    !> Load the section written by sim_sources_section (after the rest of a checkpoint).
    subroutine sim_sources_restore(sim, ints, reals, err)
        type(sim_type), intent(inout) :: sim
        integer(i4), intent(in) :: ints(:)
        real(dp), intent(in) :: reals(:)
        type(error_type), intent(inout) :: err
        integer :: stat
        real(dp) :: e
        call sources_unpack(sim%src, ints, reals, e, stat)
        if (stat /= 0) then
            call raise(err, err_input, 'the checkpoint''s driven regions are inconsistent')
            return
        end if
        sim%acc(e_driven) = e
    end subroutine sim_sources_restore
end module hidem_sources_sim
