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
!! - vn is the half-step velocity (velocity Verlet); the dashpot takes the full-step
!!   velocity vn + fn dt / (2 m*), solved with this contact's own force (the factor
!!   1 / (1 + gamma dt / (2 m*)) below), which removes the O(dt) error in e;
!! - the contact starts inside a step, and the linear law's force jumps there (by the
!!   dashpot's gamma |vn|) and has a kink where it is clipped, Hertz's rises steeply
!!   (delta^(1/4) dashpot): the first step (both laws) and the last (linear) take the mean
!!   of the continuous force over their kick (linear_end_steps, hertz_first_step), so e
!!   does not depend on where in a step the contact starts.
module hidem_contact_normal
    use hidem_kinds, only: dp
    implicit none
    private

    public :: linear_normal, hertz_normal, hertz_normal_energy, linear_normal_energy
    public :: damped_normal, linear_end_steps, damped_normal_work, hertz_first_step

contains

    !> The normal force of a step from the elastic force fel [N] and the dashpot gamma
    !! [N s/m] at the half-step normal speed vn [m/s]: the dashpot at the full-step speed
    !! (fu, unclipped), then clipped at zero (fn). m* meff [kg], dt [s].
    pure subroutine damped_normal(fel, gamma, meff, vn, dt, fu, fn)
        real(dp), intent(in) :: fel, gamma, meff, vn, dt
        real(dp), intent(out) :: fu, fn
        real(dp) :: hm
        hm = (0.5_dp * dt) / meff
        fu = (fel - gamma * vn) / (1.0_dp + gamma * hm)
        fn = max(fu, 0.0_dp)
    end subroutine damped_normal

    !> Linear law: the force of the first step in contact (the overlap of the step
    !! before, delta + vn dt, was <= 0) and of the last step with a force (the next
    !! step's, predicted from this one's, is <= 0): the mean over the step's kick of the
    !! continuous force, which is 0 before the start and after the clip. fu [N]: this
    !! step's unclipped force (damped_normal); fn: in, fu clipped; out, the step's force.
    !! The branch-free form (every division taken, then selected) is the one
    !! hidem_contact_batch vectorises; the same operations give the same bits.
    pure subroutine linear_end_steps(kn, gamma, meff, delta, vn, dt, fu, fn)
        real(dp), intent(in) :: kn, gamma, meff, delta, vn, dt, fu
        real(dp), intent(inout) :: fn
        real(dp), parameter :: tiny2 = tiny(1.0_dp)
        real(dp) :: c, hm, tau, f0, v1, f1, r, fs, fe
        logical :: first, last
        hm = (0.5_dp * dt) / meff
        c = 1.0_dp / (1.0_dp + gamma * hm)
        ! first step: the contact began a time tau ago, where the force jumped from 0 to
        ! f0 (the dashpot alone) and rose to fu; the step's kick spans dt/2 either side
        first = vn < 0.0_dp .and. delta + vn * dt <= 0.0_dp
        tau = delta / max(-vn * dt, tiny2)
        f0 = fu - c * kn * delta
        fs = 0.5_dp * fu + 0.5_dp * (f0 + fu) * tau
        ! last step: the next step's force f1 (at the velocity this force gives) is <= 0;
        ! the force falls linearly from fu to f1 and is clipped where it crosses zero
        v1 = vn + 2.0_dp * hm * fu
        f1 = c * (kn * (delta - v1 * dt) - gamma * v1)
        last = vn > 0.0_dp .and. f1 <= 0.0_dp
        r = fu / max(fu - f1, tiny2)
        fe = 0.5_dp * fu * (1.0_dp + r)
        fn = merge(fs, merge(fe, fn, last), first)
        fn = merge(fn, 0.0_dp, fu > 0.0_dp)
    end subroutine linear_end_steps

    !> Linear spring-dashpot. k_tan: the tangent stiffness d(fn)/d(delta) [N/m];
    !! gamma: the dashpot coefficient [N s/m]; fel: the elastic force kn delta [N];
    !! fn: the step's normal force (clipped, end steps included) [N].
    pure subroutine linear_normal(kn, zeta, meff, delta, vn, dt, fn, fel, k_tan, gamma)
        real(dp), intent(in) :: kn, zeta, meff, delta, vn, dt
        real(dp), intent(out) :: fn, fel, k_tan, gamma
        real(dp) :: fu
        gamma = 2.0_dp * zeta * sqrt(meff * kn)
        fel = kn * delta
        call damped_normal(fel, gamma, meff, vn, dt, fu, fn)
        call linear_end_steps(kn, gamma, meff, delta, vn, dt, fu, fn)
        k_tan = kn
    end subroutine linear_normal

    !> Hertz with restitution damping, from the roots the caller shares with the
    !! tangential part: sr = sqrt(R*), sd = sqrt(delta), q = sqrt(sd), sm = sqrt(sr m*),
    !! sqkh = sqrt(4/3 E*) (so sqrt(kh m* sd) = sqkh sm q). k_tan = 2 E* sqrt(R* delta) [N/m].
    !! fel: the elastic force kh delta^(3/2) [N]; fn: the step's force (clipped) [N].
    pure subroutine hertz_normal(estar, sqkh, alpha, sr, sd, q, sm, meff, delta, vn, dt, &
            fn, fel, k_tan, gamma)
        real(dp), intent(in) :: estar, sqkh, alpha, sr, sd, q, sm, meff, delta, vn, dt
        real(dp), intent(out) :: fn, fel, k_tan, gamma
        real(dp) :: kh, fu, dl, sdl
        kh = (4.0_dp / 3.0_dp) * estar * sr
        gamma = alpha * sqkh * sm * q
        fel = kh * delta * sd
        call damped_normal(fel, gamma, meff, vn, dt, fu, fn)
        if (vn < 0.0_dp .and. delta + vn * dt <= 0.0_dp) then
            dl = delta - 0.5_dp * vn * dt
            sdl = sqrt(dl)
            call hertz_first_step(kh * dl * sdl, alpha * sqkh * sm * sqrt(sdl), gamma, meff, &
                delta, vn, dt, fn)
        end if
        k_tan = 1.5_dp * kh * sd
    end subroutine hertz_normal

    !> Hertz: the force of the first step in contact (the overlap of the step before,
    !! delta + vn dt, was <= 0): the mean over the step's kick of the continuous force
    !! from the contact's start, where it rises as s^(3/2) (spring) and s^(1/4) (dashpot)
    !! with the time s since the start, so that the sampled force of the step misses by
    !! up to a percent of e, depending on where in the step the contact starts. The
    !! overlap at the end of the kick is dl = delta - vn dt / 2 (> 0), where the spring
    !! force is fel_l [N] and the dashpot gamma_l [N s/m]; the impulse up to there is
    !! (fel_l / (5/2) + gamma_l |vn| / (5/4)) dl / |vn|, over dt, with this step's
    !! full-step factor 1 / (1 + gamma dt / (2 m*)). fn [N] out.
    pure subroutine hertz_first_step(fel_l, gamma_l, gamma, meff, delta, vn, dt, fn)
        real(dp), intent(in) :: fel_l, gamma_l, gamma, meff, delta, vn, dt
        real(dp), intent(out) :: fn
        real(dp) :: hm, w
        hm = (0.5_dp * dt) / meff
        w = (delta - 0.5_dp * vn * dt) / (-vn * dt)
        fn = (0.4_dp * fel_l - 0.8_dp * gamma_l * vn) * w / (1.0_dp + gamma * hm)
    end subroutine hertz_first_step

    !> Energy the dashpot dissipates in one step [J]: the work of the non-elastic part of
    !! the step's force fn against the full-step normal speed, (fel - fn)(vn + fn dt/(2 m*)) dt.
    !! (Declared here so both kernels use one expression.)
    pure function damped_normal_work(fel, fn, meff, vn, dt) result(w)
        real(dp), intent(in) :: fel, fn, meff, vn, dt
        real(dp) :: w, hm
        hm = (0.5_dp * dt) / meff
        w = (fel - fn) * (vn + fn * hm) * dt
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
