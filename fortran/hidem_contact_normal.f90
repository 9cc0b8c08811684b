!> Normal contact laws: the linear spring-dashpot and Hertz with restitution damping.
!!
!! Sign convention: delta > 0 is the overlap [m]; vn = (v_i - v_j) . n is the normal
!! relative speed with n pointing from the partner to particle i (vn < 0 approaching);
!! fn is the normal force on i along n [N] (positive = repulsive).
!!
!! Linear (Cundall & Strack 1979):  fn = kn delta - 2 zeta sqrt(m* kn) vn
!! Hertz (Hertz 1882; damping of Tsuji et al. 1992, as in LIGGGHTS):
!!     fn = kh delta^(3/2) - alpha sqrt(kh m*) delta^(1/4) vn,   kh = 4/3 E* sqrt(R*)
!!
!! Three things make the discrete force that of the continuous law (docs/physics.md):
!! - the force is clipped at fn >= 0: a cohesionless contact never pulls, so friction,
!!   capped at mu fn, acts through the whole normal impulse; zeta and alpha are fitted to
!!   the clipped law (hidem_materials), so both laws still give the requested e;
!! - vn is the half-step velocity (velocity Verlet), which lags: the dashpot is scaled
!!   by (1 - gamma dt / (4 m*)) (damped_normal), which removes the O(dt) error in e;
!! - the contact starts inside a step, and the linear law's force jumps there (by the
!!   dashpot's gamma |vn|) and has a kink where it is clipped, Hertz's dashpot rises
!!   steeply (delta^(1/4)): the first step (both laws) and the last (linear) take the
!!   mean of the continuous force over their kick (linear_end_steps, hertz_first_step),
!!   so e does not depend on where in a step the contact starts.
module hidem_contact_normal
    use hidem_kinds, only: dp
    implicit none
    private

    public :: linear_normal, hertz_normal, hertz_normal_energy, linear_normal_energy
    public :: damped_normal, linear_end_steps, damped_normal_work, hertz_first_step

contains

    !> The normal force of a step from the elastic force fel [N] and the dashpot gamma
    !! [N s/m] at the half-step normal speed vn [m/s]: gd, the dashpot corrected for the
    !! half step's lag, gamma (1 - gamma dt / (4 m*)) [N s/m]; fu = fel - gd vn, the
    !! force unclipped; fn = max(fu, 0). m* meff [kg], dt [s].
    !! (Velocity Verlet with the dashpot on v - a dt/2 acts as the continuous law with
    !! kn and gamma both over (1 - gamma dt / (2 m*)), zeta over its square root: e was
    !! low by O(dt). Scaling the dashpot alone undoes that to first order and leaves a
    !! resting contact, vn = 0, as it is.)
    pure subroutine damped_normal(fel, gamma, meff, vn, dt, gd, fu, fn)
        real(dp), intent(in) :: fel, gamma, meff, vn, dt
        real(dp), intent(out) :: gd, fu, fn
        gd = gamma * max(1.0_dp - gamma * ((0.25_dp * dt) / meff), 0.0_dp)
        fu = fel - gd * vn
        fn = max(fu, 0.0_dp)
    end subroutine damped_normal

    !> Linear law: the force of the first step in contact (the overlap of the step
    !! before, delta + vn dt, was <= 0) and of the last step with a force (the next
    !! step's, predicted from this one's, is <= 0): the mean over the step's kick of the
    !! continuous force, which is 0 before the start and after the clip. gd: the dashpot
    !! and fu [N] this step's unclipped force (damped_normal); fn: in, fu clipped; out,
    !! the step's force. The branch-free form (every division taken, then selected) is
    !! the one hidem_contact_batch vectorises.
    pure subroutine linear_end_steps(kn, delta, vn, dt, fu, fn)
        real(dp), intent(in) :: kn, delta, vn, dt, fu
        real(dp), intent(inout) :: fn
        real(dp), parameter :: tiny2 = tiny(1.0_dp)
        real(dp) :: tau, f0, f1, r, fs, fe
        logical :: first, last
        ! first step: the contact began a time tau ago, where the force jumped from 0 to
        ! f0 (the dashpot alone) and rose to fu; the step's kick spans dt/2 either side
        first = vn < 0.0_dp .and. delta + vn * dt <= 0.0_dp
        tau = delta / max(-vn * dt, tiny2)
        f0 = fu - kn * delta
        fs = 0.5_dp * fu + 0.5_dp * (f0 + fu) * tau
        ! last step: the next step's force f1, at the next overlap delta - vn dt, is <= 0;
        ! the force falls linearly from fu to f1 and is clipped where it crosses zero
        ! (vn is kept: the particles' accelerations are not known here, and taking this
        ! contact's force for one would end a loaded resting contact at omega dt > 1)
        f1 = fu - kn * vn * dt
        last = vn > 0.0_dp .and. f1 <= 0.0_dp
        r = fu / max(fu - f1, tiny2)
        fe = 0.5_dp * fu * (1.0_dp + r)
        fn = merge(fs, merge(fe, fn, last), first)
        fn = merge(fn, 0.0_dp, fu > 0.0_dp)
    end subroutine linear_end_steps

    !> Linear spring-dashpot. k_tan: the tangent stiffness d(fn)/d(delta) [N/m];
    !! gamma: the dashpot coefficient [N s/m]; fel: the elastic force kn delta [N];
    !! fd: the dashpot's sampled force gd vn [N] (damped_normal); fn: the step's normal
    !! force (clipped, end steps included) [N].
    pure subroutine linear_normal(kn, zeta, meff, delta, vn, dt, fn, fel, fd, k_tan, gamma)
        real(dp), intent(in) :: kn, zeta, meff, delta, vn, dt
        real(dp), intent(out) :: fn, fel, fd, k_tan, gamma
        real(dp) :: gd, fu
        gamma = 2.0_dp * zeta * sqrt(meff * kn)
        fel = kn * delta
        call damped_normal(fel, gamma, meff, vn, dt, gd, fu, fn)
        fd = gd * vn
        call linear_end_steps(kn, delta, vn, dt, fu, fn)
        k_tan = kn
    end subroutine linear_normal

    !> Hertz with restitution damping, from the roots the caller shares with the
    !! tangential part: sr = sqrt(R*), sd = sqrt(delta), q = sqrt(sd), sm = sqrt(sr m*),
    !! sqkh = sqrt(4/3 E*) (so sqrt(kh m* sd) = sqkh sm q). k_tan = 2 E* sqrt(R* delta) [N/m].
    !! fel: the elastic force kh delta^(3/2) [N]; fd: the dashpot's sampled force gd vn
    !! [N]; fn: the step's force (clipped, the first step's mean) [N].
    pure subroutine hertz_normal(estar, sqkh, alpha, sr, sd, q, sm, meff, delta, vn, dt, &
            fn, fel, fd, k_tan, gamma)
        real(dp), intent(in) :: estar, sqkh, alpha, sr, sd, q, sm, meff, delta, vn, dt
        real(dp), intent(out) :: fn, fel, fd, k_tan, gamma
        real(dp) :: kh, gd, fu, dl
        kh = (4.0_dp / 3.0_dp) * estar * sr
        gamma = alpha * sqkh * sm * q
        fel = kh * delta * sd
        call damped_normal(fel, gamma, meff, vn, dt, gd, fu, fn)
        fd = gd * vn
        if (vn < 0.0_dp .and. delta + vn * dt <= 0.0_dp) then
            dl = delta - 0.5_dp * vn * dt
            call hertz_first_step(fel, alpha * sqkh * sm * sqrt(sqrt(dl)) &
                * max(1.0_dp - gamma * ((0.25_dp * dt) / meff), 0.0_dp), delta, vn, dt, fn)
        end if
        k_tan = 1.5_dp * kh * sd
    end subroutine hertz_normal

    !> Hertz: the force of the first step in contact (the overlap of the step before,
    !! delta + vn dt, was <= 0): the spring fel [N] as sampled, the dashpot as the mean
    !! over the step's kick from the contact's start, where it rises as s^(1/4) with the
    !! time s since the start (its sample misses by up to a percent of e, depending on
    !! where in the step the contact starts; the spring's s^(3/2) is sampled well). The
    !! overlap at the end of the kick is dl = delta - vn dt / 2 (> 0), where the dashpot
    !! is gamma_l [N s/m] (with the lag correction of damped_normal at delta); its
    !! impulse up to there is gamma_l |vn| dl / |vn| / (5/4), over dt. fn [N] out.
    pure subroutine hertz_first_step(fel, gamma_l, delta, vn, dt, fn)
        real(dp), intent(in) :: fel, gamma_l, delta, vn, dt
        real(dp), intent(out) :: fn
        fn = fel - 0.8_dp * gamma_l * vn * ((delta - 0.5_dp * vn * dt) / (-vn * dt))
    end subroutine hertz_first_step

    !> Energy the dashpot dissipates in one step [J]: the work of the dashpot and the
    !! clip at the sampled force, min(fd, fel) vn dt, fd = gd vn (damped_normal; fel - fd
    !! clipped at zero leaves fel - min(fd, fel)). The first- and last-step means
    !! correct the impulse the samples miss, an integration error the ledger's closure
    !! measures, not a dissipation.
    pure function damped_normal_work(fel, fd, vn, dt) result(w)
        real(dp), intent(in) :: fel, fd, vn, dt
        real(dp) :: w
        w = min(fd, fel) * vn * dt
    end function damped_normal_work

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
