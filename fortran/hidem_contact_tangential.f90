!> Tangential contact: an incremental spring with a dashpot and a Coulomb slider
!! (Cundall & Strack 1979; Mindlin's no-slip stiffness for Hertz, as in LIGGGHTS).
!!
!! The spring xi [m] is the history of the card. Each step it is first turned into the
!! current tangent plane (keeping its length), then stretched by vt dt. The force on
!! particle i is ft = -kt xi - gt vt; when |ft| > mu fn it slides: ft is cut to mu fn
!! and the spring is reset so that -kt xi - gt vt = ft (as LAMMPS does).
module hidem_contact_tangential
    use hidem_kinds, only: dp
    implicit none
    private

    public :: tangential_force

contains

    !> kt [N/m], gt [N s/m], mu [-], fn_pos = max(fn, 0) [N], vt tangential relative
    !! velocity [m/s], nrm unit normal, dt [s], incr: stretch the spring this call.
    !! ediss: energy dissipated in this step by the dashpot and the slider [J].
    pure subroutine tangential_force(kt, gt, mu, fn_pos, vt, nrm, dt, incr, xi, ft, ediss)
        real(dp), intent(in) :: kt, gt, mu, fn_pos, vt(3), nrm(3), dt
        logical, intent(in) :: incr
        real(dp), intent(inout) :: xi(3)
        real(dp), intent(out) :: ft(3), ediss
        real(dp) :: xn, old2, new2, flim, f2, u0
        xn = xi(1) * nrm(1) + xi(2) * nrm(2) + xi(3) * nrm(3)
        if (xn /= 0.0_dp) then
            old2 = xi(1)**2 + xi(2)**2 + xi(3)**2
            xi = xi - xn * nrm
            new2 = xi(1)**2 + xi(2)**2 + xi(3)**2
            if (new2 > 0.0_dp) xi = xi * sqrt(old2 / new2)
        end if
        u0 = 0.5_dp * kt * (xi(1)**2 + xi(2)**2 + xi(3)**2)
        if (incr) xi = xi + vt * dt
        ft = -kt * xi - gt * vt
        flim = mu * fn_pos
        f2 = ft(1)**2 + ft(2)**2 + ft(3)**2
        if (f2 > flim * flim) then
            if (f2 > 0.0_dp) then
                ft = ft * (flim / sqrt(f2))
            else
                ft = 0.0_dp
            end if
            if (kt > 0.0_dp) then
                xi = -(ft + gt * vt) / kt
            else
                xi = 0.0_dp
            end if
        end if
        if (incr) then
            ediss = -(ft(1) * vt(1) + ft(2) * vt(2) + ft(3) * vt(3)) * dt &
                - (0.5_dp * kt * (xi(1)**2 + xi(2)**2 + xi(3)**2) - u0)
        else
            ediss = 0.0_dp
        end if
    end subroutine tangential_force
end module hidem_contact_tangential
