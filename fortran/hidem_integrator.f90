!> Time integration: velocity Verlet (kick-drift-kick, the default) or symplectic Euler,
!! for translation and rotation; the scheme is chosen per simulation (integrator_type).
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
!!
!! Symplectic (semi-implicit) Euler, scheme_symplectic_euler (docs/integrators.md):
!!   first_half_kick:   v <- v + dt a(t),  w <- w + dt alpha(t),  x <- x + dt v
!!   (candidate check, then forces at x(t+dt) with v(t+dt))
!!   second_half_kick:  nothing to add (v is already v(t+dt)); the energies are summed
!! First order in dt, symplectic, not time-reversible. Its positions obey the same
!! recurrence as Verlet's, x(t+dt) - 2 x(t) + x(t-dt) = dt^2 a(x(t), (x(t) - x(t-dt))/dt),
!! with the dashpot on the same velocity (x(t+dt) - x(t))/dt; they differ in the first
!! step of a run from a given state (v(t) + dt a against v(t) + dt/2 a) and in the
!! velocity reported at the whole step. Hence the same stability limit
!! (stable_step_factor) and a first-order error in the positions under a force present
!! at the start (free fall: x lags by g t dt / 2, v exact; tests/test_integrators.py).
module hidem_integrator
    use hidem_kinds, only: dp
    use hidem_integrator_loops, only: kick_drift, kicks, scheme_verlet, &
        scheme_symplectic_euler
    use hidem_errors, only: error_type, raise, err_input
    use hidem_particles, only: particles_type
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    implicit none
    private

    public :: body_force_type, first_half_kick, second_half_kick
    public :: potential_energy
    public :: integrator_type, integrator_select, scheme_name, stable_step_factor
    public :: scheme_verlet, scheme_symplectic_euler, n_schemes

    !> number of schemes (ids 0 .. n_schemes - 1)
    integer, parameter :: n_schemes = 2

    !> The time integration scheme of a simulation (the checkpoint carries the id).
    type :: integrator_type
        integer :: scheme = scheme_verlet   !< scheme_verlet or scheme_symplectic_euler
    end type integrator_type

    !> Body forces: uniform gravity g and central gravity mu (x - c) / |x - c|^3.
    type :: body_force_type
        real(dp) :: g(3) = 0.0_dp          !< uniform gravity [m/s^2]
        logical :: central = .false.
        real(dp) :: center(3) = 0.0_dp     !< attracting point [m]
        real(dp) :: mu = 0.0_dp            !< G M of the attracting body [m^3/s^2]
    end type body_force_type

contains

    !> Choose the scheme by id (0 velocity Verlet, 1 symplectic Euler); refused, with the
    !! integrator unchanged, for any other id. Between runs either scheme continues from the
    !! state (positions, whole-step velocities and the forces there).
    subroutine integrator_select(integ, scheme, err)
        type(integrator_type), intent(inout) :: integ
        integer, intent(in) :: scheme
        type(error_type), intent(inout) :: err
        character(len=120) :: m
        if (scheme < 0 .or. scheme >= n_schemes) then
            write(m, '(a,i0,a)') 'integrator scheme id ', scheme, &
                ' is unknown: 0 (verlet) or 1 (symplectic_euler)'
            call raise(err, err_input, m)
            return
        end if
        integ%scheme = scheme
    end subroutine integrator_select

    !> The scheme's name, as Python and the program's namelist spell it.
    pure function scheme_name(scheme) result(name)
        integer, intent(in) :: scheme
        character(len=:), allocatable :: name
        select case (scheme)
        case (scheme_symplectic_euler)
            name = 'symplectic_euler'
        case default
            name = 'verlet'
        end select
    end function scheme_name

    !> The scheme's critical step over velocity Verlet's (hidem_critical_step multiplies
    !! its Verlet estimate by it). Symplectic Euler: 1, exactly, for the damped scenes too:
    !! its position recurrence, with the dashpot on (x(t+dt) - x(t))/dt, is Verlet's (see
    !! the module's opening), so a mode of frequency omega and damping ratio zeta is stable
    !! for omega dt < 2 (sqrt(1 + zeta^2) - zeta) in both (tests/test_integrators.py
    !! measures the threshold of each).
    pure function stable_step_factor(scheme) result(f)
        integer, intent(in) :: scheme
        real(dp) :: f
        select case (scheme)
        case (scheme_symplectic_euler)
            f = 1.0_dp
        case default
            f = 1.0_dp
        end select
    end function stable_step_factor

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
    !! integ: the scheme (symplectic Euler: the whole kick, v += dt a, then the drift).
    subroutine first_half_kick(p, bf, dt, rotation, nthreads, dmax2, integ)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        integer, intent(in) :: nthreads
        real(dp), intent(out) :: dmax2
        type(integrator_type), intent(in) :: integ
        call kick_drift(p%n, p%pos, p%vel, p%omega, p%force, p%torque, p%mass, p%inertia, &
            p%fixed, p%pos0, bf%g, bf%central, bf%center, bf%mu, dt, rotation, nthreads, dmax2, &
            integ%scheme)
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
    !! integ: the scheme (symplectic Euler: no kick here, the energies and with next the
    !! next step's kick and drift).
    subroutine second_half_kick(p, bf, dt, rotation, next, nthreads, bad, wfixed, ke, re, &
            pe, dmax2, integ, wdrive)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation, next
        integer, intent(in) :: nthreads
        integer, intent(out) :: bad
        real(dp), intent(out) :: wfixed, ke, re, pe, wdrive
        real(dp), intent(inout) :: dmax2
        type(integrator_type), intent(in) :: integ
        real(dp) :: d2
        call kicks(p%n, p%pos, p%vel, p%omega, p%force, p%torque, p%mass, p%inertia, &
            p%fixed, p%pos0, bf%g, bf%central, bf%center, bf%mu, dt, rotation, next, &
            nthreads, wfixed, ke, re, pe, d2, wdrive, integ%scheme)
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
