!> Pressure loads (hidem_loads) on a whole simulation: set by the contract and the
!! program (whose load file this reads), read back for Python.
module hidem_loads_sim
    use hidem_kinds, only: dp, i4
    use hidem_errors, only: error_type
    use hidem_state, only: sim_type
    use hidem_loads, only: loads_set, loads_read_file
    implicit none
    private

    public :: sim_set_pressure_load, sim_read_load_file, sim_get_pressure_load

contains

    !> Set the pressure load (hidem_loads' loads_set; user indices 1-based). The forces
    !! are evaluated anew at the next run, so that the first step sees the load.
    subroutine sim_set_pressure_load(sim, n, user, dir, area, p0, alpha, beta, t0, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: n
        integer(i4), intent(in) :: user(n)
        real(dp), intent(in) :: dir(3, n), area(n), p0, alpha, beta, t0
        type(error_type), intent(inout) :: err
        call loads_set(sim%loads, n, user, dir, area, p0, alpha, beta, t0, sim%p%n, err)
        if (err%code == 0) sim%forces_valid = .false.
    end subroutine sim_set_pressure_load

    !> The program's load file with the pulse of its &loads group.
    subroutine sim_read_load_file(sim, path, p0, alpha, beta, t0, err)
        type(sim_type), intent(inout) :: sim
        character(len=*), intent(in) :: path
        real(dp), intent(in) :: p0, alpha, beta, t0
        type(error_type), intent(inout) :: err
        call loads_read_file(sim%loads, path, p0, alpha, beta, t0, sim%p%n, err)
        if (err%code == 0) sim%forces_valid = .false.
    end subroutine sim_read_load_file

    !> The load's particles (user indices, 1-based), unit directions, areas [m^2] and
    !! the forces of the last force phase [N] (n: as many as there are loads).
    subroutine sim_get_pressure_load(sim, n, user, dir, area, force)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: n
        integer(i4), intent(out) :: user(n)
        real(dp), intent(out) :: dir(3, n), area(n), force(3, n)
        user = sim%loads%user(1:n)
        dir = sim%loads%dir(:, 1:n)
        area = sim%loads%area(1:n)
        force = sim%loads%fprev(:, 1:n)
    end subroutine sim_get_pressure_load
end module hidem_loads_sim
