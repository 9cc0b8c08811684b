!> Materials and the combining rules that turn two materials into one contact pair.
!!
!! A material is given by its Young modulus E [Pa], Poisson ratio nu, density rho
!! [kg/m^3], coefficient of restitution e, Coulomb friction mu, rolling friction mu_r,
!! and, for the linear law, a normal stiffness kn [N/m] with kt = kt_ratio * kn.
!!
!! Combining rules for a pair (i, j) (the standard ones, e.g. Johnson 1985; LIGGGHTS):
!!   1/E*  = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j
!!   1/G*  = (2 - nu_i)/G_i + (2 - nu_j)/G_j,        G = E / (2 (1 + nu))
!!   kn    = 2 kn_i kn_j / (kn_i + kn_j)             (harmonic mean: like-on-like gives kn)
!!   e, mu, mu_r: geometric mean of the two values
!! Index 0 is the rigid partner (a wall without a material): its terms drop out of
!! E* and G*, kn is the particle's own, and e, mu, mu_r are the particle's.
module hidem_materials
    use hidem_kinds, only: dp, pi
    implicit none
    private

    public :: material_type, pair_type, build_pair_table, harmonic_mean
    public :: hertz_alpha_from_restitution, linear_zeta_from_restitution
    public :: law_linear, law_hertz

    integer, parameter :: law_linear = 1   !< linear spring-dashpot + Coulomb slider
    integer, parameter :: law_hertz = 2    !< Hertz-Mindlin with restitution-based damping

    type :: material_type
        real(dp) :: young = 1.0e7_dp          !< Young modulus E [Pa]
        real(dp) :: poisson = 0.25_dp         !< Poisson ratio nu [-]
        real(dp) :: density = 2500.0_dp       !< density rho [kg/m^3]
        real(dp) :: restitution = 0.5_dp      !< normal coefficient of restitution e [-]
        real(dp) :: friction = 0.5_dp         !< Coulomb sliding friction mu [-]
        real(dp) :: rolling_friction = 0.0_dp !< rolling friction mu_r [-]
        real(dp) :: kn = 1.0e4_dp             !< linear-law normal stiffness [N/m]
        real(dp) :: kt_ratio = 2.0_dp/7.0_dp  !< linear-law kt / kn [-]
    end type material_type

    !> Everything a contact kernel needs about a pair of materials.
    type :: pair_type
        real(dp) :: estar = 0.0_dp    !< effective Young modulus E* [Pa]
        real(dp) :: gstar = 0.0_dp    !< effective shear modulus G* [Pa]
        real(dp) :: kn = 0.0_dp       !< linear normal stiffness [N/m]
        real(dp) :: kt = 0.0_dp       !< linear tangential stiffness [N/m]
        real(dp) :: e = 1.0_dp        !< restitution [-]
        real(dp) :: damp = 0.0_dp     !< zeta (linear) or alpha (Hertz), see the contact modules
        real(dp) :: mu = 0.0_dp       !< sliding friction [-]
        real(dp) :: mur = 0.0_dp      !< rolling friction [-]
        real(dp) :: sqkh = 0.0_dp     !< sqrt(4/3 E*), so that sqrt(kh m*) = sqkh sqrt(sqrt(R*) m*)
        real(dp) :: sqkt = 0.0_dp     !< sqrt(8 G*), likewise for the Mindlin stiffness
    end type pair_type

contains

    !> The combining rule of the linear law's stiffnesses [N/m]: 2 ka kb / (ka + kb),
    !! and 0 (not 0/0) when both are 0 (kt_ratio = 0 in both materials).
    pure function harmonic_mean(ka, kb) result(k)
        real(dp), intent(in) :: ka, kb
        real(dp) :: k
        k = 0.0_dp
        if (ka + kb > 0.0_dp) k = 2.0_dp * ka * kb / (ka + kb)
    end function harmonic_mean

    !> Fill table(0:nmat, 1:nmat): table(a, b) is the pair of partner material a
    !! (0 = rigid) with particle material b.
    subroutine build_pair_table(mats, law, table)
        type(material_type), intent(in) :: mats(:)
        integer, intent(in) :: law
        type(pair_type), intent(out) :: table(0:size(mats), 1:size(mats))
        integer :: a, b, nmat
        real(dp) :: ga, gb, inv_e, inv_g
        real(dp), allocatable :: cache_e(:), cache_d(:)
        integer :: ncache, k
        logical :: found

        nmat = size(mats)
        allocate(cache_e(0:(nmat + 1)**2), cache_d(0:(nmat + 1)**2))
        ncache = 0
        do b = 1, nmat
            gb = mats(b)%young / (2.0_dp * (1.0_dp + mats(b)%poisson))
            do a = 0, nmat
                if (a == 0) then
                    inv_e = (1.0_dp - mats(b)%poisson**2) / mats(b)%young
                    inv_g = (2.0_dp - mats(b)%poisson) / gb
                    table(a, b)%kn = mats(b)%kn
                    table(a, b)%kt = mats(b)%kt_ratio * mats(b)%kn
                    table(a, b)%e = mats(b)%restitution
                    table(a, b)%mu = mats(b)%friction
                    table(a, b)%mur = mats(b)%rolling_friction
                else
                    ga = mats(a)%young / (2.0_dp * (1.0_dp + mats(a)%poisson))
                    inv_e = (1.0_dp - mats(b)%poisson**2) / mats(b)%young &
                        + (1.0_dp - mats(a)%poisson**2) / mats(a)%young
                    inv_g = (2.0_dp - mats(b)%poisson) / gb + (2.0_dp - mats(a)%poisson) / ga
                    table(a, b)%kn = harmonic_mean(mats(a)%kn, mats(b)%kn)
                    table(a, b)%kt = harmonic_mean(mats(a)%kt_ratio * mats(a)%kn, &
                        mats(b)%kt_ratio * mats(b)%kn)
                    table(a, b)%e = sqrt(mats(a)%restitution * mats(b)%restitution)
                    table(a, b)%mu = sqrt(mats(a)%friction * mats(b)%friction)
                    table(a, b)%mur = sqrt(mats(a)%rolling_friction * mats(b)%rolling_friction)
                end if
                table(a, b)%estar = 1.0_dp / inv_e
                table(a, b)%gstar = 1.0_dp / inv_g
                table(a, b)%sqkh = sqrt(4.0_dp / 3.0_dp * table(a, b)%estar)
                table(a, b)%sqkt = sqrt(8.0_dp * table(a, b)%gstar)
                if (law == law_hertz) then
                    ! the ODE root-find is the only costly part: reuse it for equal e
                    found = .false.
                    do k = 1, ncache
                        if (cache_e(k) == table(a, b)%e) then
                            table(a, b)%damp = cache_d(k)
                            found = .true.
                            exit
                        end if
                    end do
                    if (.not. found) then
                        table(a, b)%damp = hertz_alpha_from_restitution(table(a, b)%e)
                        ncache = ncache + 1
                        cache_e(ncache) = table(a, b)%e
                        cache_d(ncache) = table(a, b)%damp
                    end if
                else
                    table(a, b)%damp = linear_zeta_from_restitution(table(a, b)%e)
                end if
            end do
        end do
    end subroutine build_pair_table

    !> Damping ratio zeta of the linear spring-dashpot, its force clipped at fn >= 0
    !! (hidem_contact_normal), that gives restitution e exactly.
    !!
    !! The clipped force vanishes while the spheres still overlap, where the dashpot
    !! cancels the spring, and they coast apart at that speed; the speed ratio is then
    !! (Schwager & Poeschel 2007, Granular Matter 9:465)
    !!     e = exp(-2 zeta g(zeta)),  g = arccos(zeta) / sqrt(1 - zeta^2)     (zeta < 1),
    !!                                g = arccosh(zeta) / sqrt(zeta^2 - 1)   (zeta > 1),
    !! g(1) = 1, which falls from 1 at zeta = 0 to 0 as zeta grows (an overdamped contact
    !! still rebounds); zeta is found by bisection on it. (The unclipped law's
    !! exp(-pi zeta / sqrt(1 - zeta^2)) would give a larger e than asked.)
    pure function linear_zeta_from_restitution(e) result(zeta)
        real(dp), intent(in) :: e
        real(dp) :: zeta, lo, hi, le
        integer :: it
        if (e >= 1.0_dp) then
            zeta = 0.0_dp
            return
        end if
        le = log(e)
        lo = 0.0_dp
        hi = 1.0_dp
        do while (log_restitution_linear(hi) > le .and. hi < 1.0e150_dp)
            hi = 2.0_dp * hi
        end do
        do it = 1, 200
            zeta = 0.5_dp * (lo + hi)
            if (log_restitution_linear(zeta) > le) then
                lo = zeta
            else
                hi = zeta
            end if
            if (hi - lo <= 4.0_dp * epsilon(1.0_dp) * hi) exit
        end do
        zeta = 0.5_dp * (lo + hi)
    end function linear_zeta_from_restitution

    !> ln e of the clipped linear spring-dashpot with damping ratio zeta (see above);
    !! near zeta = 1 the series g = 1 + x/3 + 2 x^2/15, x = 1 - zeta (no 0/0).
    pure function log_restitution_linear(zeta) result(le)
        real(dp), intent(in) :: zeta
        real(dp) :: le, g, x
        x = 1.0_dp - zeta
        if (abs(x) < 1.0e-3_dp) then
            g = 1.0_dp + x / 3.0_dp + 2.0_dp * x * x / 15.0_dp
        else if (zeta < 1.0_dp) then
            g = acos(zeta) / sqrt(1.0_dp - zeta * zeta)
        else
            g = acosh(zeta) / sqrt(zeta * zeta - 1.0_dp)
        end if
        le = -2.0_dp * zeta * g
    end function log_restitution_linear

    !> Dimensionless damping alpha of the Hertz law F = k d^(3/2) + alpha sqrt(k m*) d^(1/4) d'
    !! that gives restitution e exactly.
    !!
    !! With this form (Tsuji et al. 1992) the restitution does not depend on the impact speed;
    !! in units where k = m* = v0 = 1 the overlap obeys x'' = -max(x^(3/2) + alpha x^(1/4) x', 0)
    !! (the force clipped at zero, as hidem_contact_normal does). That ODE is integrated with
    !! RK4 and alpha found by bisection, so e is reproduced to about 1e-6 (the usual
    !! closed-form fits, made for the unclipped force, are off by a few percent at low e).
    function hertz_alpha_from_restitution(e) result(alpha)
        real(dp), intent(in) :: e
        real(dp) :: alpha
        real(dp) :: lo, hi, mid
        integer :: it
        if (e >= 1.0_dp) then
            alpha = 0.0_dp
            return
        end if
        lo = 0.0_dp
        hi = 1.0_dp
        do while (restitution_of_alpha(hi) > e .and. hi < 1.0e3_dp)
            hi = 2.0_dp * hi
        end do
        do it = 1, 60
            mid = 0.5_dp * (lo + hi)
            if (restitution_of_alpha(mid) > e) then
                lo = mid
            else
                hi = mid
            end if
            if (hi - lo < 1.0e-9_dp * hi) exit
        end do
        alpha = 0.5_dp * (lo + hi)
    end function hertz_alpha_from_restitution

    !> Restitution of the dimensionless Hertz impact with damping alpha, the force clipped
    !! at zero (RK4, h = 2e-4).
    pure function restitution_of_alpha(alpha) result(e)
        real(dp), intent(in) :: alpha
        real(dp) :: e
        real(dp), parameter :: h = 2.0e-4_dp, tmax = 200.0_dp
        real(dp) :: x, v, k1x, k1v, k2x, k2v, k3x, k3v, k4x, k4v, xn, vn, t, s
        x = 0.0_dp
        v = 1.0_dp
        t = 0.0_dp
        e = 0.0_dp
        do while (t < tmax)
            k1x = v
            k1v = acc(x, v)
            k2x = v + 0.5_dp * h * k1v
            k2v = acc(x + 0.5_dp * h * k1x, k2x)
            k3x = v + 0.5_dp * h * k2v
            k3v = acc(x + 0.5_dp * h * k2x, k3x)
            k4x = v + h * k3v
            k4v = acc(x + h * k3x, k4x)
            xn = x + h / 6.0_dp * (k1x + 2.0_dp * k2x + 2.0_dp * k3x + k4x)
            vn = v + h / 6.0_dp * (k1v + 2.0_dp * k2v + 2.0_dp * k3v + k4v)
            t = t + h
            if (xn <= 0.0_dp .and. t > h) then
                ! linear interpolation of the velocity at the crossing x = 0
                s = x / (x - xn)
                e = -(v + s * (vn - v))
                return
            end if
            x = xn
            v = vn
        end do
    contains
        pure function acc(xx, vv) result(a)
            real(dp), intent(in) :: xx, vv
            real(dp) :: a, xp
            xp = max(xx, 0.0_dp)
            a = min(-xp * sqrt(xp) - alpha * sqrt(sqrt(xp)) * vv, 0.0_dp)
        end function acc
    end function restitution_of_alpha
end module hidem_materials
