!> Rolling resistance: the elastic-plastic spring model (EPSD2 of Iwashita & Oda 1998,
!! as in LIGGGHTS rolling_friction epsd2).
!!
!! The rolling angle theta [rad] is history. Each step it is turned into the tangent
!! plane and advanced by the rolling part of the relative angular velocity,
!! w_r = (w_i - w_j) - ((w_i - w_j) . n) n. The torque on i is mr = -kr theta with
!! kr = 2.25 k_tan mu_r^2 R*^2, limited to |mr| <= mu_r R* fn (then theta = -mr / kr).
!!
!! Energy ledger as for the tangential spring (hidem_contact_tangential): the work of the
!! mean spring torque (kr0 theta0 + kr theta)/2 . w_r dt less the change of the stored
!! energy kr |theta|^2 / 2 is dissipated (kr0: the stiffness of the step before).
module hidem_contact_rolling
    use hidem_kinds, only: dp
    use hidem_contact_tangential, only: turn_into_plane, cap_length
    implicit none
    private

    public :: rolling_torque, rolling_stiffness

contains

    !> Rolling stiffness kr [N m / rad] from the normal tangent stiffness k_tan [N/m].
    pure function rolling_stiffness(k_tan, mur, reff) result(kr)
        real(dp), intent(in) :: k_tan, mur, reff
        real(dp) :: kr
        kr = 2.25_dp * k_tan * mur**2 * reff**2
    end function rolling_stiffness

    !> Torque mr on particle i [N m]; ediss the energy dissipated by rolling slip [J].
    !! kr0: the rolling stiffness at the previous step.
    pure subroutine rolling_torque(kr, kr0, mur, reff, fn_pos, wrel, nrm, dt, incr, theta, &
            mr, ediss)
        real(dp), intent(in) :: kr, kr0, mur, reff, fn_pos, wrel(3), nrm(3), dt
        logical, intent(in) :: incr
        real(dp), intent(inout) :: theta(3)
        real(dp), intent(out) :: mr(3), ediss
        real(dp) :: wr(3), mlim, m2, theta0(3), th(3)
        ! work on a copy: a force-only evaluation (incr false) leaves the history as it is
        th = theta
        wr = wrel - (wrel(1) * nrm(1) + wrel(2) * nrm(2) + wrel(3) * nrm(3)) * nrm
        call turn_into_plane(th, nrm)
        theta0 = th
        if (incr) th = th + wr * dt
        mr = -kr * th
        mlim = mur * reff * fn_pos
        m2 = mr(1)**2 + mr(2)**2 + mr(3)**2
        if (m2 > mlim * mlim) then
            call cap_length(mr, m2, mlim)
            if (kr > 0.0_dp) then
                th = -mr / kr
            else
                th = 0.0_dp
            end if
        end if
        if (incr) then
            ediss = 0.5_dp * dot_product(kr0 * theta0 + kr * th, wr) * dt &
                - 0.5_dp * kr * (th(1)**2 + th(2)**2 + th(3)**2) &
                + 0.5_dp * kr0 * (theta0(1)**2 + theta0(2)**2 + theta0(3)**2)
            theta = th
        else
            ediss = 0.0_dp
        end if
    end subroutine rolling_torque
end module hidem_contact_rolling
