!> The critical time step of a scene (docs/stability.md).
module hidem_critical_step
    use hidem_kinds, only: dp, i4, pi
    use hidem_materials, only: build_pair_table, law_hertz, harmonic_mean, &
        linear_zeta_from_restitution
    use hidem_cards, only: card_type
    use hidem_cells, only: cells_type, cells_build, cells_free, cells_candidates
    use hidem_walls, only: wall_gap
    use hidem_state, only: sim_type
    use hidem_integrator, only: stable_step_factor
    use hidem_bonding, only: sim_bonds_critical_dt
    implicit none
    private

    public :: sim_critical_dt

contains

    !> Critical time step [s]: the largest dt at which velocity Verlet still integrates the
    !! stiffest contacts of the scene stably, with the damping and dense packings included
    !! (docs/stability.md: derivation, safety margins and the measured thresholds), times
    !! the scheme's stable_step_factor (hidem_integrator; 1 for symplectic Euler).
    !!
    !!   dtc = min over particle materials b and their partners a (the materials of other
    !!         particles, of the walls, or a rigid wall) of  D(e_ab) * t_ab,  with
    !!   D(e) = sqrt(1 + 16 zeta^2) - 4 zeta,  zeta of the clipped linear law for e
    !!         (hidem_materials' linear_zeta_from_restitution):
    !!         the stiffest mode of a dense packing (measured on a compressed FCC block in
    !!         a box: 12 contacts per sphere plus walls) has omega^2 ~ 16 k / m and modal
    !!         damping 4 zeta; Verlet with the dashpot on the half-step velocity is stable
    !!         for omega dt < 2 (sqrt(1 + zeta_m^2) - zeta_m). D = 1 for e = 1.
    !!   linear: t_ab = (1/2) sqrt(m_b / k_ab), k_ab = max(kn, 3.5 kt) * (1 + 5.6 mu_r^2)
    !!         (3.5 kt: translation plus rotation of a sphere under a tangential spring;
    !!         5.6 mu_r^2 kn: the rolling spring), m_b the smallest particle of material b.
    !!   Hertz:  t_ab = min(T_R(b) / sqrt(1 + 5.6 mu_r^2), (1/2) sqrt(m_b / k_ab(delta))),
    !!         T_R the Rayleigh time pi r sqrt(rho/G) / (0.1631 nu + 0.8766) of the smallest
    !!         particle of b (Li et al. 2005), k(delta) = 2 E* sqrt(R* delta) (1 + 5.6 mu_r^2) the
    !!         Hertz tangent stiffness at each overlap present now (from the cards, or
    !!         from a transient cell search while they are not valid), and at the peak
    !!         overlap of an impact at the
    !!         highest closing speed present, delta = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)
    !!         (Johnson 1985, eq. 11.22), v = 2 max|v_i| between particles and
    !!         max|v_i| + the fastest wall point against walls.
    !! The speeds and overlaps are those of the moment of the call (dt="auto" resolves it
    !! when a run starts). Huge without particles.
    function sim_critical_dt(sim) result(dtc)
        type(sim_type), intent(in) :: sim
        real(dp) :: dtc
        integer :: i, a, b, w, nm, ncand, k2, stat
        integer(i4) :: dummy(1)
        integer(i4), allocatable :: cand(:), candl(:)
        type(cells_type) :: cells
        real(dp) :: g, t, k, vmax, vwall, lever, rmax, rs, ms
        real(dp), allocatable :: rmin(:), mmin(:), estar(:, :), dfac(:, :), rollf(:, :)
        logical, allocatable :: partner(:)
        type(card_type), pointer :: c
        dtc = huge(1.0_dp)
        if (sim%p%n == 0 .or. sim%nmat == 0) return
        nm = sim%nmat
        allocate(rmin(0:nm), mmin(0:nm), partner(0:nm))
        allocate(estar(0:nm, nm), dfac(0:nm, nm), rollf(0:nm, nm))
        rmin = huge(1.0_dp)
        mmin = huge(1.0_dp)
        partner = .false.
        vmax = 0.0_dp
        rmax = 0.0_dp
        do i = 1, sim%p%n
            b = sim%p%mat(i)
            rmin(b) = min(rmin(b), sim%p%radius(i))
            mmin(b) = min(mmin(b), sim%p%mass(i))
            partner(b) = .true.
            vmax = max(vmax, norm2(sim%p%vel(:, i)))
            rmax = max(rmax, sim%p%radius(i))
        end do
        vwall = 0.0_dp
        do w = 1, sim%nwall
            partner(sim%walls(w)%mat) = .true.
            lever = 0.0_dp
            if (any(sim%walls(w)%omega /= 0.0_dp)) then
                do i = 1, sim%p%n
                    lever = max(lever, norm2(sim%p%pos(:, i) - sim%walls(w)%center))
                end do
                lever = lever + rmax
            end if
            vwall = max(vwall, norm2(sim%walls(w)%vel) + norm2(sim%walls(w)%omega) * lever)
        end do
        ! pair tables of the combining rules (as hidem_materials' build_pair_table, whose
        ! damping from restitution is a numerical solve too costly for this estimate)
        do b = 1, nm
            do a = 0, nm
                if (a == 0) then
                    estar(a, b) = sim%mats(b)%young / (1.0_dp - sim%mats(b)%poisson**2)
                    dfac(a, b) = damp_factor(sim%mats(b)%restitution)
                    rollf(a, b) = 1.0_dp + 5.6_dp * sim%mats(b)%rolling_friction**2
                else
                    estar(a, b) = 1.0_dp / ((1.0_dp - sim%mats(b)%poisson**2) / sim%mats(b)%young &
                        + (1.0_dp - sim%mats(a)%poisson**2) / sim%mats(a)%young)
                    dfac(a, b) = damp_factor(sqrt(sim%mats(a)%restitution * sim%mats(b)%restitution))
                    rollf(a, b) = 1.0_dp + 5.6_dp * sim%mats(a)%rolling_friction &
                        * sim%mats(b)%rolling_friction
                end if
            end do
        end do
        do b = 1, nm
            if (rmin(b) >= huge(1.0_dp)) cycle
            if (sim%model%law == law_hertz) then
                g = sim%mats(b)%young / (2.0_dp * (1.0_dp + sim%mats(b)%poisson))
                t = pi * rmin(b) * sqrt(sim%mats(b)%density / g) &
                    / (0.1631_dp * sim%mats(b)%poisson + 0.8766_dp)
                do a = 0, nm
                    if (.not. partner(a)) cycle
                    dtc = min(dtc, dfac(a, b) * t / sqrt(rollf(a, b)))
                    ! the impact at the highest closing speed: against the smallest
                    ! particle of a, or against a wall of material a
                    if (a > 0 .and. rmin(a) < huge(1.0_dp) .and. vmax > 0.0_dp) then
                        rs = rmin(a) * rmin(b) / (rmin(a) + rmin(b))
                        ms = mmin(a) * mmin(b) / (mmin(a) + mmin(b))
                        call impact(ms, rs, 2.0_dp * vmax, a, b)
                    end if
                    do w = 1, sim%nwall
                        if (sim%walls(w)%mat == a .and. vmax + vwall > 0.0_dp) then
                            call impact(mmin(b), rmin(b), vmax + vwall, a, b)
                            exit
                        end if
                    end do
                end do
            else
                k = 0.0_dp
                do a = 0, nm
                    k = max(k, pair_kn(a, b), 3.5_dp * pair_kt(a, b))
                end do
                t = 0.5_dp * sqrt(mmin(b) / (k * rollf(0, b)))
                do a = 0, nm
                    if (partner(a)) dtc = min(dtc, dfac(a, b) * t)
                end do
            end if
        end do
        ! Hertz: the largest overlaps now, contact by contact (from the cards when they
        ! are valid, else from a transient cell search: before the first run only)
        if (sim%model%law == law_hertz) then
            if (sim%cards_valid .and. allocated(sim%heads)) then
                do i = 1, sim%p%n
                    c => sim%heads(i)%p
                    do while (associated(c))
                        if (c%j > 0) then
                            call pair_overlap(i, int(c%j))
                        else if (c%j < 0) then
                            call wall_overlap(i, int(-c%j))
                        end if
                        c => c%next
                    end do
                end do
            else
                call cells_build(cells, sim%p%n, sim%p%pos, sim%p%radius, 0.0_dp, stat)
                if (stat == 0) then
                    allocate(cand(64), candl(64))
                    do i = 1, sim%p%n
                        ncand = 0
                        call cells_candidates(cells, i, sim%p%pos, sim%p%radius, 0.0_dp, &
                            dummy, .true., ncand, cand, candl)
                        do k2 = 1, ncand
                            call pair_overlap(i, int(cand(k2)))
                        end do
                        do w = 1, sim%nwall
                            call wall_overlap(i, w)
                        end do
                    end do
                    call cells_free(cells)
                end if
            end if
        end if
        ! the scheme's limit over Verlet's (hidem_integrator)
        if (dtc < huge(1.0_dp)) dtc = stable_step_factor(sim%integ%scheme) * dtc
        if (sim%bonds%on) dtc = min(dtc, sim_bonds_critical_dt(sim))
    contains
        subroutine pair_overlap(ii, jj)
            integer, intent(in) :: ii, jj
            real(dp) :: dd
            dd = sim%p%radius(ii) + sim%p%radius(jj) - norm2(sim%p%pos(:, ii) - sim%p%pos(:, jj))
            if (dd > 0.0_dp) call stiff(min(sim%p%mass(ii), sim%p%mass(jj)), &
                estar(sim%p%mat(jj), sim%p%mat(ii)), sim%p%radius(ii) * sim%p%radius(jj) &
                / (sim%p%radius(ii) + sim%p%radius(jj)), dd, sim%p%mat(jj), sim%p%mat(ii))
        end subroutine pair_overlap
        subroutine wall_overlap(ii, ww)
            integer, intent(in) :: ii, ww
            real(dp) :: dd
            dd = -wall_gap(sim%walls(ww), sim%p%pos(:, ii), sim%p%radius(ii))
            if (dd > 0.0_dp) call stiff(sim%p%mass(ii), estar(sim%walls(ww)%mat, sim%p%mat(ii)), &
                sim%p%radius(ii), dd, sim%walls(ww)%mat, sim%p%mat(ii))
        end subroutine wall_overlap
        !> Peak overlap of a Hertz impact of m* mm [kg], R* rr [m] at closing speed vv
        !! [m/s] (Johnson 1985, 11.22), then its dense-packing step.
        subroutine impact(mm, rr, vv, aa, bb)
            real(dp), intent(in) :: mm, rr, vv
            integer, intent(in) :: aa, bb
            real(dp) :: dd
            dd = (15.0_dp * mm * vv * vv / (16.0_dp * estar(aa, bb) * sqrt(rr)))**0.4_dp
            call stiff(mmin(bb), estar(aa, bb), rr, dd, aa, bb)
        end subroutine impact
        !> The dense-packing step of a Hertz contact of overlap dd [m]: min into dtc.
        subroutine stiff(mm, ee, rr, dd, aa, bb)
            real(dp), intent(in) :: mm, ee, rr, dd
            integer, intent(in) :: aa, bb
            real(dp) :: kk
            kk = 2.0_dp * ee * sqrt(rr * dd) * rollf(aa, bb)
            if (kk > 0.0_dp) dtc = min(dtc, dfac(aa, bb) * 0.5_dp * sqrt(mm / kk))
        end subroutine stiff
        !> D(e) = sqrt(1 + 16 zeta^2) - 4 zeta (see above).
        real(dp) function damp_factor(e)
            real(dp), intent(in) :: e
            real(dp) :: z
            if (e >= 1.0_dp) then
                damp_factor = 1.0_dp
            else
                z = linear_zeta_from_restitution(e)
                damp_factor = sqrt(1.0_dp + 16.0_dp * z * z) - 4.0_dp * z
            end if
        end function damp_factor
        real(dp) function pair_kn(aa, bb)
            integer, intent(in) :: aa, bb
            if (aa == 0) then
                pair_kn = sim%mats(bb)%kn
            else
                pair_kn = harmonic_mean(sim%mats(aa)%kn, sim%mats(bb)%kn)
            end if
        end function pair_kn
        real(dp) function pair_kt(aa, bb)
            integer, intent(in) :: aa, bb
            pair_kt = sim%mats(bb)%kn * sim%mats(bb)%kt_ratio
            if (aa /= 0) pair_kt = harmonic_mean(sim%mats(aa)%kn * sim%mats(aa)%kt_ratio, &
                pair_kt)
        end function pair_kt
    end function sim_critical_dt
end module hidem_critical_step
