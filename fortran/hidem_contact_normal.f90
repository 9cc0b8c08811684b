!> Normal contact laws: the linear spring-dashpot and Hertz with restitution damping.
!!
!! Sign convention: delta > 0 is the overlap [m]; vn = (v_i - v_j) . n is the normal
!! relative speed with n pointing from the partner to particle i (vn < 0 approaching);
!! fn is the normal force on i along n [N] (positive = repulsive).
!!
!! Linear (Cundall & Strack 1979):  fn = kn delta - 2 zeta sqrt(m* kn) vn
!! Hertz (Hertz 1882; damping of Tsuji et al. 1992, as in LIGGGHTS):
!!     fn = kh delta^(3/2) - alpha sqrt(kh m*) delta^(1/4) vn,   kh = 4/3 E* sqrt(R*)
!! zeta and alpha are found from the restitution in hidem_materials, so both laws give
!! the requested e exactly (the force is not clipped at zero; the contact ends when the
!! overlap does, which is what the restitution formulas assume).
module hidem_contact_normal
    use hidem_kinds, only: dp
    implicit none
    private

    public :: linear_normal, hertz_normal, hertz_normal_energy, linear_normal_energy

contains

    !> Linear spring-dashpot. kt_tan: the tangent stiffness d(fn)/d(delta) [N/m];
    !! gamma: the dashpot coefficient [N s/m].
    pure subroutine linear_normal(kn, zeta, meff, delta, vn, fn, k_tan, gamma)
        real(dp), intent(in) :: kn, zeta, meff, delta, vn
        real(dp), intent(out) :: fn, k_tan, gamma
        gamma = 2.0_dp * zeta * sqrt(meff * kn)
        fn = kn * delta - gamma * vn
        k_tan = kn
    end subroutine linear_normal

    !> Hertz with restitution damping, from the roots the caller shares with the
    !! tangential part: sr = sqrt(R*), sd = sqrt(delta), q = sqrt(sd), sm = sqrt(sr m*),
    !! sqkh = sqrt(4/3 E*) (so sqrt(kh m* sd) = sqkh sm q). k_tan = 2 E* sqrt(R* delta) [N/m].
    pure subroutine hertz_normal(estar, sqkh, alpha, sr, sd, q, sm, delta, vn, fn, k_tan, gamma)
        real(dp), intent(in) :: estar, sqkh, alpha, sr, sd, q, sm, delta, vn
        real(dp), intent(out) :: fn, k_tan, gamma
        real(dp) :: kh
        kh = (4.0_dp / 3.0_dp) * estar * sr
        gamma = alpha * sqkh * sm * q
        fn = kh * delta * sd - gamma * vn
        k_tan = 1.5_dp * kh * sd
    end subroutine hertz_normal

    !> Elastic energy of a Hertz contact, 8/15 E* sqrt(R*) delta^(5/2) [J].
    pure function hertz_normal_energy(estar, reff, delta) result(u)
        real(dp), intent(in) :: estar, reff, delta
        real(dp) :: u
        u = (8.0_dp / 15.0_dp) * estar * sqrt(reff) * delta**2 * sqrt(delta)
    end function hertz_normal_energy

    !> Elastic energy of a linear contact, kn delta^2 / 2 [J].
    pure function linear_normal_energy(kn, delta) result(u)
        real(dp), intent(in) :: kn, delta
        real(dp) :: u
        u = 0.5_dp * kn * delta**2
    end function linear_normal_energy
end module hidem_contact_normal
