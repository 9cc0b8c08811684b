!> Tangential contact: an incremental spring with a dashpot and a Coulomb slider
!! (Cundall & Strack 1979; Mindlin's no-slip stiffness for Hertz, as in LIGGGHTS).
!!
!! The spring xi [m] is the history of the card. Each step it is first turned into the
!! current tangent plane (keeping its length), then stretched by vt dt. The force on
!! particle i is ft = -kt xi - gt vt; when |ft| > mu fn it slides: ft is cut to mu fn
!! and the spring alone carries it, xi = -ft / kt (the dashpot is idle while sliding, as
!! in Cundall & Strack's slider and LIGGGHTS). So |ft| <= mu fn always, and the energy
!! held by the spring, kt |xi|^2 / 2 <= (mu fn)^2 / (2 kt), goes to zero with the normal
!! force: a contact that ends while sliding takes no unbooked energy with it.
!!
!! Energy ledger: over one step the particles put the work of the mean spring force,
!! (kt0 xi0 + kt xi)/2 . vt dt, plus the dashpot's gt |vt|^2 dt into the contact (the
!! trapezoid is what velocity Verlet's kinetic energy change sums to); what of it is not
!! stored, kt |xi|^2/2 - kt0 |xi0|^2/2, is dissipated. kt0 is the stiffness of the step
!! before (Hertz-Mindlin: kt follows the overlap, so the stored energy changes with it).
!! While the contact sticks without dashpot this is zero up to that stiffness change.
module hidem_contact_tangential
    use hidem_kinds, only: dp
    implicit none
    private

    public :: tangential_force, turn_into_plane, cap_length

contains

    !> Turn a spring vector v into the plane normal to nrm, keeping its length (the
    !! contact plane turns with the particles between steps).
    pure subroutine turn_into_plane(v, nrm)
        real(dp), intent(inout) :: v(3)
        real(dp), intent(in) :: nrm(3)
        real(dp) :: vn, old2, new2
        vn = v(1) * nrm(1) + v(2) * nrm(2) + v(3) * nrm(3)
        if (vn /= 0.0_dp) then
            old2 = v(1)**2 + v(2)**2 + v(3)**2
            v = v - vn * nrm
            new2 = v(1)**2 + v(2)**2 + v(3)**2
            if (new2 > 0.0_dp) v = v * sqrt(old2 / new2)
        end if
    end subroutine turn_into_plane

    !> Scale v (|v|^2 = v2) down to length lim (the Coulomb or rolling limit).
    pure subroutine cap_length(v, v2, lim)
        real(dp), intent(inout) :: v(3)
        real(dp), intent(in) :: v2, lim
        if (v2 > 0.0_dp) then
            v = v * (lim / sqrt(v2))
        else
            v = 0.0_dp
        end if
    end subroutine cap_length

    !> kt [N/m] (kt0: its value at the previous step), gt [N s/m], mu [-],
    !! fn_pos = max(fn, 0) [N], vt tangential relative velocity [m/s], nrm unit normal,
    !! dt [s], incr: stretch the spring this call.
    !! ediss: energy dissipated in this step by the dashpot and the slider [J].
    pure subroutine tangential_force(kt, kt0, gt, mu, fn_pos, vt, nrm, dt, incr, xi, ft, ediss)
        real(dp), intent(in) :: kt, kt0, gt, mu, fn_pos, vt(3), nrm(3), dt
        logical, intent(in) :: incr
        real(dp), intent(inout) :: xi(3)
        real(dp), intent(out) :: ft(3), ediss
        real(dp) :: flim, f2, xi0(3), gd, x(3)
        ! work on a copy: a force-only evaluation (incr false) leaves the history as it is
        x = xi
        call turn_into_plane(x, nrm)
        xi0 = x
        if (incr) x = x + vt * dt
        ft = -kt * x - gt * vt
        gd = gt
        flim = mu * fn_pos
        f2 = ft(1)**2 + ft(2)**2 + ft(3)**2
        if (f2 > flim * flim) then
            call cap_length(ft, f2, flim)
            if (kt > 0.0_dp) then
                x = -ft / kt
            else
                x = 0.0_dp
                ft = 0.0_dp
            end if
            gd = 0.0_dp
        end if
        if (incr) then
            ediss = gd * (vt(1)**2 + vt(2)**2 + vt(3)**2) * dt &
                + 0.5_dp * dot_product(kt0 * xi0 + kt * x, vt) * dt &
                - 0.5_dp * kt * (x(1)**2 + x(2)**2 + x(3)**2) &
                + 0.5_dp * kt0 * (xi0(1)**2 + xi0(2)**2 + xi0(3)**2)
            xi = x
        else
            ediss = 0.0_dp
        end if
    end subroutine tangential_force
end module hidem_contact_tangential
