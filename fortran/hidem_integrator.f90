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
module hidem_integrator
    use hidem_kinds, only: dp, i1
    use hidem_particles, only: particles_type
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    implicit none
    private

    public :: body_force_type, first_half_kick, second_half_kick, body_accel
    public :: potential_energy

    !> Body forces: uniform gravity g and central gravity mu (x - c) / |x - c|^3.
    type :: body_force_type
        real(dp) :: g(3) = 0.0_dp          !< uniform gravity [m/s^2]
        logical :: central = .false.
        real(dp) :: center(3) = 0.0_dp     !< attracting point [m]
        real(dp) :: mu = 0.0_dp            !< G M of the attracting body [m^3/s^2]
    end type body_force_type

contains

    !> Body acceleration at x [m/s^2].
    pure function body_accel(bf, x) result(a)
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: x(3)
        real(dp) :: a(3), r(3), d2
        a = bf%g
        if (bf%central) then
            r = x - bf%center
            d2 = r(1)**2 + r(2)**2 + r(3)**2
            if (d2 > 0.0_dp) a = a - bf%mu * r / (d2 * sqrt(d2))
        end if
    end function body_accel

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

    !> Half kick and drift; returns the largest squared displacement since pos0.
    !! Forces (and, with rotation, torques) are zeroed on the way, once read: the force
    !! phase that follows adds to zero without a pass of its own over the arrays
    !! (sim_forces' zeroed argument).
    subroutine first_half_kick(p, bf, dt, rotation, dmax2)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        real(dp), intent(out) :: dmax2
        call kick_drift(p%n, p%pos, p%vel, p%omega, p%force, p%torque, p%mass, p%inertia, &
            p%fixed, p%pos0, bf, dt, rotation, dmax2)
    end subroutine first_half_kick

    subroutine kick_drift(n, pos, vel, omega, force, torque, mass, inertia, fixed, pos0, bf, &
            dt, rotation, dmax2)
        integer, intent(in) :: n
        real(dp), intent(inout) :: pos(3, *), vel(3, *), omega(3, *), force(3, *), torque(3, *)
        real(dp), intent(in) :: mass(*), inertia(*), pos0(3, *)
        integer(i1), intent(in) :: fixed(*)
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        real(dp), intent(out) :: dmax2
        integer :: i
        real(dp) :: h, a(3), d2, hm, hi
        h = 0.5_dp * dt
        dmax2 = 0.0_dp
        a = bf%g
        do i = 1, n
            if (fixed(i) == 0_i1) then
                if (bf%central) a = body_accel(bf, pos(:, i))
                hm = h / mass(i)
                vel(1, i) = vel(1, i) + hm * force(1, i) + h * a(1)
                vel(2, i) = vel(2, i) + hm * force(2, i) + h * a(2)
                vel(3, i) = vel(3, i) + hm * force(3, i) + h * a(3)
                if (rotation) then
                    hi = h / inertia(i)
                    omega(1, i) = omega(1, i) + hi * torque(1, i)
                    omega(2, i) = omega(2, i) + hi * torque(2, i)
                    omega(3, i) = omega(3, i) + hi * torque(3, i)
                end if
            end if
            force(:, i) = 0.0_dp
            if (rotation) torque(:, i) = 0.0_dp
            pos(1, i) = pos(1, i) + dt * vel(1, i)
            pos(2, i) = pos(2, i) + dt * vel(2, i)
            pos(3, i) = pos(3, i) + dt * vel(3, i)
            d2 = (pos(1, i) - pos0(1, i))**2 + (pos(2, i) - pos0(2, i))**2 &
                + (pos(3, i) - pos0(3, i))**2
            dmax2 = max(dmax2, d2)
        end do
    end subroutine kick_drift

    !> Second half kick. Returns the kinetic and rotational energy of the free particles
    !! and their potential energy in the body forces [J] (summed on the way, for the
    !! divergence guard); bad: index of the first particle whose velocity is not finite
    !! (0 if none); wfixed: work done this step by the prescribed particles [J].
    subroutine second_half_kick(p, bf, dt, rotation, bad, wfixed, ke, re, pe)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        integer, intent(out) :: bad
        real(dp), intent(out) :: wfixed, ke, re, pe
        integer :: i
        call kick(p%n, p%pos, p%vel, p%omega, p%force, p%torque, p%mass, p%inertia, p%fixed, &
            bf, dt, rotation, wfixed, ke, re, pe)
        bad = 0
        if (.not. ieee_is_finite(ke + re)) then
            do i = 1, p%n
                if (.not. (all(ieee_is_finite(p%vel(:, i))) &
                    .and. all(ieee_is_finite(p%omega(:, i))))) then
                    bad = i
                    exit
                end if
            end do
            if (bad == 0) bad = 1
        end if
    end subroutine second_half_kick

    subroutine kick(n, pos, vel, omega, force, torque, mass, inertia, fixed, bf, dt, rotation, &
            wfixed, ke, re, pe)
        integer, intent(in) :: n
        real(dp), intent(in) :: pos(3, *), force(3, *), torque(3, *), mass(*), inertia(*)
        real(dp), intent(inout) :: vel(3, *), omega(3, *)
        integer(i1), intent(in) :: fixed(*)
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        real(dp), intent(out) :: wfixed, ke, re, pe
        integer :: i
        real(dp) :: h, a(3), hm, hi, r(3), d
        h = 0.5_dp * dt
        wfixed = 0.0_dp
        ke = 0.0_dp
        re = 0.0_dp
        pe = 0.0_dp
        a = bf%g
        do i = 1, n
            if (fixed(i) == 0_i1) then
                if (bf%central) then
                    a = body_accel(bf, pos(:, i))
                    r = pos(:, i) - bf%center
                    d = sqrt(r(1)**2 + r(2)**2 + r(3)**2)
                    if (d > 0.0_dp) pe = pe - bf%mu * mass(i) / d
                end if
                hm = h / mass(i)
                vel(1, i) = vel(1, i) + hm * force(1, i) + h * a(1)
                vel(2, i) = vel(2, i) + hm * force(2, i) + h * a(2)
                vel(3, i) = vel(3, i) + hm * force(3, i) + h * a(3)
                ke = ke + mass(i) * (vel(1, i)**2 + vel(2, i)**2 + vel(3, i)**2)
                pe = pe - mass(i) * (bf%g(1) * pos(1, i) + bf%g(2) * pos(2, i) &
                    + bf%g(3) * pos(3, i))
                if (rotation) then
                    hi = h / inertia(i)
                    omega(1, i) = omega(1, i) + hi * torque(1, i)
                    omega(2, i) = omega(2, i) + hi * torque(2, i)
                    omega(3, i) = omega(3, i) + hi * torque(3, i)
                    re = re + inertia(i) * (omega(1, i)**2 + omega(2, i)**2 + omega(3, i)**2)
                end if
            else
                ! the particle's neighbours act on it with force(:, i); it works on them
                wfixed = wfixed - dt * (force(1, i) * vel(1, i) + force(2, i) * vel(2, i) &
                    + force(3, i) * vel(3, i))
                if (rotation) wfixed = wfixed - dt * (torque(1, i) * omega(1, i) &
                    + torque(2, i) * omega(2, i) + torque(3, i) * omega(3, i))
            end if
        end do
        ke = 0.5_dp * ke
        re = 0.5_dp * re
    end subroutine kick
end module hidem_integrator
