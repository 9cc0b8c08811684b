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
    subroutine first_half_kick(p, bf, dt, rotation, dmax2)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        real(dp), intent(out) :: dmax2
        integer :: i
        real(dp) :: h, a(3), d2
        h = 0.5_dp * dt
        dmax2 = 0.0_dp
        do i = 1, p%n
            if (p%fixed(i) == 0_i1) then
                if (bf%central) then
                    a = body_accel(bf, p%pos(:, i))
                else
                    a = bf%g
                end if
                p%vel(:, i) = p%vel(:, i) + h * (p%force(:, i) / p%mass(i) + a)
                if (rotation) p%omega(:, i) = p%omega(:, i) + h * p%torque(:, i) / p%inertia(i)
            end if
            p%pos(:, i) = p%pos(:, i) + dt * p%vel(:, i)
            d2 = (p%pos(1, i) - p%pos0(1, i))**2 + (p%pos(2, i) - p%pos0(2, i))**2 &
                + (p%pos(3, i) - p%pos0(3, i))**2
            dmax2 = max(dmax2, d2)
        end do
    end subroutine first_half_kick

    !> Second half kick. bad: index of the first particle whose velocity is not finite
    !! (0 if none). wfixed: work done this step by the prescribed particles [J].
    subroutine second_half_kick(p, bf, dt, rotation, bad, wfixed)
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt
        logical, intent(in) :: rotation
        integer, intent(out) :: bad
        real(dp), intent(out) :: wfixed
        integer :: i
        real(dp) :: h, a(3), s
        h = 0.5_dp * dt
        s = 0.0_dp
        wfixed = 0.0_dp
        do i = 1, p%n
            if (p%fixed(i) == 0_i1) then
                if (bf%central) then
                    a = body_accel(bf, p%pos(:, i))
                else
                    a = bf%g
                end if
                p%vel(:, i) = p%vel(:, i) + h * (p%force(:, i) / p%mass(i) + a)
                s = s + 0.0_dp * (p%vel(1, i) + p%vel(2, i) + p%vel(3, i))
                if (rotation) then
                    p%omega(:, i) = p%omega(:, i) + h * p%torque(:, i) / p%inertia(i)
                    s = s + 0.0_dp * (p%omega(1, i) + p%omega(2, i) + p%omega(3, i))
                end if
            else
                ! the particle's neighbours act on it with force(:, i); it works on them
                wfixed = wfixed - dt * (dot_product(p%force(:, i), p%vel(:, i)) &
                    + dot_product(p%torque(:, i), p%omega(:, i)))
            end if
        end do
        bad = 0
        if (.not. ieee_is_finite(s)) then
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
end module hidem_integrator
