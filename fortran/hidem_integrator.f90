!> Time integration: velocity Verlet (kick-drift-kick) for translation and rotation.
!!
!! One step of size dt, with a(x) = F/m + g(x) and alpha = T/I (spheres: I scalar, so no
!! gyroscopic term):
!!   first_half_kick:   v <- v + dt/2 a(t),  w <- w + dt/2 alpha(t),  x <- x + dt v
!!   (candidate check, then forces at x(t+dt) with the half-step velocities)
!!   second_half_kick:  v <- v + dt/2 a(t+dt),  w <- w + dt/2 alpha(t+dt)
!! Positions are those of the leapfrog / central-difference scheme; velocities are
!! reported at whole steps. Velocity-dependent forces (dashpots, the tangential spring
!! increment vt dt) use the half-step velocity, which is the central difference of the
!! positions. Second order in dt for conservative forces, time-reversible, symplectic.
!! Particles with motion prescribed (fixed = 1) keep v and w and are only drifted.
!! Within a run, second_half_kick (with next) does one step's second half kick and the
!! next step's first half kick and drift in one pass over the particles, with the same operations in
!! the same order as the two passes: the same numbers, bit for bit, however a run is cut
!! into chunks (tests/test_motion.py). The loops are in hidem_integrator_loops.f90,
!! compiled on their own (see there for why); nthreads OpenMP threads share them, in
!! blocks of particles whose energy sums are added in block order (the same bits for
!! any number of threads).
module hidem_integrator
    use hidem_kinds, only: dp
    use hidem_integrator_loops, only: kick_drift, kicks
    use hidem_particles, only: particles_type
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    implicit none
    private

    public :: body_force_type, first_half_kick, second_half_kick
    public :: potential_energy

    !> Body forces: uniform gravity g and central gravity mu (x - c) / |x - c|^3.
    type :: body_force_type
        real(dp) :: g(3) = 0.0_dp          !< uniform gravity [m/s^2]
        logical :: central = .false.
        real(dp) :: center(3) = 0.0_dp     !< attracting point [m]
        real(dp) :: mu = 0.0_dp            !< G M of the attracting body [m^3/s^2]
    end type body_force_type

contains

    !> Potential energy of the body forces over the free particles [J].
    pure function potential_energy(bf, p) result(u)
        type(body_force_type), intent(in) :: bf
        type(particles_type), intent(in) :: p
        real(dp) :: u
        integer :: i
        u = 0.0_dp
        do i = 1, p%n
            if (p%fixed(i) /= 0) cycle
            u = u - p%mass(i) * dot_product(bf%g, p%pos(:, i))
            if (bf%central) u = u - bf%mu * p%mass(i) / max(norm2(p%pos(:, i) - bf%center), &
                tiny(1.0_dp))
        end do
    end function potential_energy

    !> Half kick and drift; returns the largest squared displacement since pos0 [m^2].
    !! Forces (and, with rotation, torques) are zeroed on the way, once read: the force
    !! phase that follows adds to zero without a pass of its own over the arrays
    !! (sim_forces' zeroed argument).
    subroutine first_half_kick(p, bf, dt, rotation, nthreads, dmax2)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        integer, intent(in) :: nthreads
        real(dp), intent(out) :: dmax2
        call kick_drift(p%n, p%pos, p%vel, p%omega, p%force, p%torque, p%mass, p%inertia, &
            p%fixed, p%pos0, bf%g, bf%central, bf%center, bf%mu, dt, rotation, nthreads, dmax2)
    end subroutine first_half_kick

    !> Second half kick. Returns the kinetic and rotational energy of the free particles
    !! and their potential energy in the body forces [J] (summed on the way, for the
    !! divergence guard); bad: index of the first particle whose velocity is not finite
    !! (0 if none); wfixed: work done this step by the particles the user prescribed,
    !! wdrive: by those a driven region moves (hidem_sources) [J]. With next
    !! (within a run; a run's last step goes without, so that velocities are reported at
    !! whole steps) the next step's first half kick and drift follow in the same pass over
    !! the particles, with the same operations as first_half_kick, bit for bit, and dmax2
    !! is set as first_half_kick sets it [m^2]; the energies are those of the whole step.
    subroutine second_half_kick(p, bf, dt, rotation, next, nthreads, bad, wfixed, ke, re, &
            pe, dmax2, wdrive)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation, next
        integer, intent(in) :: nthreads
        integer, intent(out) :: bad
        real(dp), intent(out) :: wfixed, ke, re, pe, wdrive
        real(dp), intent(inout) :: dmax2
        real(dp) :: d2
        call kicks(p%n, p%pos, p%vel, p%omega, p%force, p%torque, p%mass, p%inertia, &
            p%fixed, p%pos0, bf%g, bf%central, bf%center, bf%mu, dt, rotation, next, &
            nthreads, wfixed, ke, re, pe, d2, wdrive)
        if (next) dmax2 = d2
        bad = first_bad(p, ke + re)
    end subroutine second_half_kick

    !> Index of the first particle with a non-finite velocity or spin, tested only when
    !! the energy sum e is not finite (0 if it is).
    function first_bad(p, e) result(bad)
        type(particles_type), intent(in) :: p
        real(dp), intent(in) :: e
        integer :: bad, i
        bad = 0
        if (ieee_is_finite(e)) return
        do i = 1, p%n
            if (.not. (all(ieee_is_finite(p%vel(:, i))) &
                .and. all(ieee_is_finite(p%omega(:, i))))) then
                bad = i
                exit
            end if
        end do
        if (bad == 0) bad = 1
    end function first_bad
end module hidem_integrator
