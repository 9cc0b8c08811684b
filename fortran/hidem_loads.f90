!> External pressure loads (issue 21, the blasting scene): a set of particles (a
!! borehole's lining) each pushed along its own fixed direction by a pressure pulse
!! acting on its own area, F_k(t) = P(t) A_k n_k, with the pulse of a detonation
!! P(t) = P0 xi (exp(-alpha tau) - exp(-beta tau)), tau = t - t0 >= 0 (0 before t0),
!! xi = 1 / (exp(-alpha t*) - exp(-beta t*)) so that the peak, at
!! t* = ln(beta / alpha) / (beta - alpha), is P0 (docs/loads.md).
!!
!! The pulse is evaluated here, in the core, at every force phase (at the time of the
!! positions the forces are for), so the Python layer and the program give the same bits.
!! The loads' work is booked in the ledger's external entry: per step the trapezoid
!! dt/2 (F_n + F_n+1) . v_n+1/2 plus dt^2 / (8 m) (|F_n+1|^2 - |F_n|^2), which for
!! velocity Verlet is exactly the change of kinetic energy that the load alone gives a
!! free particle (the second term telescopes; it is what makes the whole-step kinetic
!! energy agree). The force of the previous step (fprev) is kept for it and travels in
!! the checkpoint.
!!
!! Invariants: user(k) is the user index (1-based) of the k-th loaded particle; at(k) is
!! its index in the core's order, valid while p%uidx(at(k)) == user(k), checked at every
!! application (O(number of loads)) and rebuilt from p%uidx when it fails (a spatial
!! sort reorders the particles). A particle whose motion is prescribed (p%fixed /= 0)
!! carries no load. Cost: a scene without loads never calls this module (ld%on false).
module hidem_loads
    use hidem_kinds, only: dp, i4, i8
    use hidem_errors, only: error_type, raise, err_input, err_state
    use hidem_particles, only: particles_type
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    implicit none
    private

    public :: loads_type, loads_set, loads_apply, loads_pressure, loads_pack, loads_unpack
    public :: loads_sizes, loads_check_run, loads_read_file

    type :: loads_type
        logical :: on = .false.
        integer :: n = 0                         !< loaded particles
        real(dp) :: p0 = 0.0_dp                  !< peak pressure [Pa]
        real(dp) :: alpha = 0.0_dp, beta = 0.0_dp !< decay and rise rates [1/s], alpha < beta
        real(dp) :: xi = 0.0_dp                  !< normalisation: the peak is p0
        real(dp) :: t0 = 0.0_dp                  !< start of the pulse [s]
        integer(i4), allocatable :: user(:)      !< user index (1-based) of each load
        integer(i4), allocatable :: at(:)        !< its index in the core's order
        real(dp), allocatable :: dir(:, :)       !< unit direction of the force (3, n)
        real(dp), allocatable :: area(:)         !< area the pressure acts on [m^2]
        real(dp), allocatable :: fprev(:, :)     !< the load force of the last force phase [N]
    end type loads_type

contains

    !> The pulse's pressure [Pa] at time t [s].
    pure function loads_pressure(ld, t) result(p)
        type(loads_type), intent(in) :: ld
        real(dp), intent(in) :: t
        real(dp) :: p, tau
        tau = t - ld%t0
        if (tau < 0.0_dp) then
            p = 0.0_dp
        else
            p = ld%p0 * ld%xi * (exp(-ld%alpha * tau) - exp(-ld%beta * tau))
        end if
    end function loads_pressure

    !> Set the load: n particles by user index user(n) (1-based, among npart), each with
    !! a direction dir(3, n) (normalised here) and an area(n) [m^2], the pulse's peak
    !! pressure p0 [Pa], rates alpha < beta [1/s] and start t0 [s]. Refused with nothing
    !! changed for a bad value, a repeated or unknown index, or a load set already.
    subroutine loads_set(ld, n, user, dir, area, p0, alpha, beta, t0, npart, err)
        type(loads_type), intent(inout) :: ld
        integer, intent(in) :: n, npart
        integer(i4), intent(in) :: user(n)
        real(dp), intent(in) :: dir(3, n), area(n), p0, alpha, beta, t0
        type(error_type), intent(inout) :: err
        character(len=300) :: m
        logical, allocatable :: seen(:)
        real(dp) :: d, ts
        integer :: k
        if (ld%on) then
            call raise(err, err_state, 'a pressure load is set already (one per simulation)')
            return
        end if
        if (n < 1) then
            call raise(err, err_input, 'a pressure load needs at least one particle')
            return
        end if
        call need_positive('P0', p0, ' Pa')
        call need_positive('alpha', alpha, ' 1/s')
        call need_positive('beta', beta, ' 1/s')
        if (err%code /= 0) return
        if (.not. alpha < beta) then
            write(m, '(a,es12.5,a,es12.5,a)') 'alpha = ', alpha, ' 1/s must be < beta = ', &
                beta, ' 1/s (alpha is the slow decay, beta the fast rise)'
            call raise(err, err_input, m)
            return
        end if
        if (.not. ieee_is_finite(t0)) then
            call raise(err, err_input, 't0 must be finite')
            return
        end if
        allocate(seen(max(npart, 1)))
        seen = .false.
        do k = 1, n
            if (user(k) < 1 .or. user(k) > npart) then
                write(m, '(a,i0,a,i0,a,i0,a)') 'load ', k - 1, ': particle index ', &
                    user(k) - 1, ' is not in 0..', npart - 1, ' (the particles there are)'
                call raise(err, err_input, m)
                return
            end if
            if (seen(user(k))) then
                write(m, '(a,i0,a,i0,a)') 'load ', k - 1, ': particle ', user(k) - 1, &
                    ' is loaded twice'
                call raise(err, err_input, m)
                return
            end if
            seen(user(k)) = .true.
            d = norm2(dir(:, k))
            if (.not. (ieee_is_finite(d) .and. d > 0.0_dp)) then
                write(m, '(a,i0,a)') 'load ', k - 1, &
                    ': the direction must be finite and not zero'
                call raise(err, err_input, m)
                return
            end if
            if (.not. (ieee_is_finite(area(k)) .and. area(k) > 0.0_dp)) then
                write(m, '(a,i0,a,es12.5,a)') 'load ', k - 1, ': area = ', area(k), &
                    ' m^2 must be finite and > 0'
                call raise(err, err_input, m)
                return
            end if
        end do
        ld%n = n
        ld%p0 = p0
        ld%alpha = alpha
        ld%beta = beta
        ts = log(beta / alpha) / (beta - alpha)
        ld%xi = 1.0_dp / (exp(-alpha * ts) - exp(-beta * ts))
        ld%t0 = t0
        allocate(ld%user(n), ld%at(n), ld%dir(3, n), ld%area(n), ld%fprev(3, n))
        ld%user = user
        ld%at = 0
        do k = 1, n
            ld%dir(:, k) = dir(:, k) / norm2(dir(:, k))
        end do
        ld%area = area
        ld%fprev = 0.0_dp
        ld%on = .true.
    contains
        subroutine need_positive(name, x, unit)
            character(len=*), intent(in) :: name, unit
            real(dp), intent(in) :: x
            if (err%code /= 0) return
            if (.not. (ieee_is_finite(x) .and. x > 0.0_dp)) then
                write(m, '(a,a,es12.5,a,a)') name, ' = ', x, trim(unit), &
                    ' must be finite and > 0'
                call raise(err, err_input, m)
            end if
        end subroutine need_positive
    end subroutine loads_set

    !> A run with loads is refused where the loaded particles could change under it:
    !! sinks and sources (they remove and insert particles).
    subroutine loads_check_run(ld, nexchange, err)
        type(loads_type), intent(in) :: ld
        integer, intent(in) :: nexchange
        type(error_type), intent(inout) :: err
        if (ld%on .and. nexchange > 0) call raise(err, err_state, 'a pressure load ' // &
            'cannot be used with sinks or sources in this version (driven regions can)')
    end subroutine loads_check_run

    !> Add the load forces at time t [s] to p%force; with incr (a step's force phase,
    !! the velocities at the half step), add their work over the step [J] to work.
    subroutine loads_apply(ld, p, t, dt, incr, work)
        type(loads_type), intent(inout) :: ld
        type(particles_type), intent(inout) :: p
        real(dp), intent(in) :: t, dt
        logical, intent(in) :: incr
        real(dp), intent(inout) :: work
        real(dp) :: pr, f(3), w
        integer :: k, i
        call loads_map(ld, p)
        pr = loads_pressure(ld, t)
        w = 0.0_dp
        do k = 1, ld%n
            i = ld%at(k)
            if (p%fixed(i) /= 0) then
                f = 0.0_dp
            else
                f = (pr * ld%area(k)) * ld%dir(:, k)
                p%force(:, i) = p%force(:, i) + f
            end if
            if (incr) w = w + 0.5_dp * dt * dot_product(ld%fprev(:, k) + f, p%vel(:, i)) &
                + dt * dt / (8.0_dp * p%mass(i)) * (sum(f**2) - sum(ld%fprev(:, k)**2))
            ld%fprev(:, k) = f
        end do
        if (incr) work = work + w
    end subroutine loads_apply

    !> at(:) from p%uidx when any entry no longer names its particle.
    subroutine loads_map(ld, p)
        type(loads_type), intent(inout) :: ld
        type(particles_type), intent(in) :: p
        integer(i4), allocatable :: inv(:)
        integer :: k, i
        logical :: stale
        stale = .false.
        do k = 1, ld%n
            i = ld%at(k)
            if (i < 1 .or. i > p%n) then
                stale = .true.
            else if (p%uidx(i) /= ld%user(k)) then
                stale = .true.
            end if
            if (stale) exit
        end do
        if (.not. stale) return
        allocate(inv(p%n))
        do i = 1, p%n
            inv(p%uidx(i)) = i
        end do
        do k = 1, ld%n
            ld%at(k) = inv(ld%user(k))
        end do
    end subroutine loads_map

    !> Sizes of the checkpoint section: ni integers, nr reals.
    subroutine loads_sizes(ld, ni, nr)
        type(loads_type), intent(in) :: ld
        integer, intent(out) :: ni, nr
        ni = 1 + ld%n
        nr = 5 + 7 * ld%n
    end subroutine loads_sizes

    !> The checkpoint section: ints [n, user(n)], reals [p0, alpha, beta, xi, t0,
    !! dir(3, n), area(n), fprev(3, n)].
    subroutine loads_pack(ld, ints, reals)
        type(loads_type), intent(in) :: ld
        integer(i4), intent(out) :: ints(:)
        real(dp), intent(out) :: reals(:)
        integer :: n
        n = ld%n
        ints(1) = int(n, i4)
        ints(2:1 + n) = ld%user(1:n)
        reals(1:5) = [ld%p0, ld%alpha, ld%beta, ld%xi, ld%t0]
        reals(6:5 + 3 * n) = reshape(ld%dir(:, 1:n), [3 * n])
        reals(6 + 3 * n:5 + 4 * n) = ld%area(1:n)
        reals(6 + 4 * n:5 + 7 * n) = reshape(ld%fprev(:, 1:n), [3 * n])
    end subroutine loads_pack

    !> The inverse of loads_pack (npart: the particles of the checkpoint). Refused when
    !! the section does not fit together.
    subroutine loads_unpack(ld, ints, reals, npart, err)
        type(loads_type), intent(inout) :: ld
        integer(i4), intent(in) :: ints(:)
        real(dp), intent(in) :: reals(:)
        integer, intent(in) :: npart
        type(error_type), intent(inout) :: err
        integer :: n
        n = ints(1)
        if (n < 1 .or. size(ints) /= 1 + n .or. size(reals) /= 5 + 7 * n) then
            call raise(err, err_input, 'the pressure load section is corrupt')
            return
        end if
        if (minval(ints(2:1 + n)) < 1 .or. maxval(ints(2:1 + n)) > npart) then
            call raise(err, err_input, 'the pressure load section names particles ' // &
                'the checkpoint has not')
            return
        end if
        ld = loads_type()
        ld%n = n
        allocate(ld%user(n), ld%at(n), ld%dir(3, n), ld%area(n), ld%fprev(3, n))
        ld%user = ints(2:1 + n)
        ld%at = 0
        ld%p0 = reals(1)
        ld%alpha = reals(2)
        ld%beta = reals(3)
        ld%xi = reals(4)
        ld%t0 = reals(5)
        ld%dir = reshape(reals(6:5 + 3 * n), [3, n])
        ld%area = reals(6 + 3 * n:5 + 4 * n)
        ld%fprev = reshape(reals(6 + 4 * n:5 + 7 * n), [3, n])
        ld%on = .true.
    end subroutine loads_unpack

    !> The program's load file (docs/loads.md): 'HIDEML01', version 1 (int32), n
    !! (int32), then user indices (n int32, 1-based), directions (3 n float64), areas
    !! (n float64), little-endian as the machine writes it. The pulse comes from &loads.
    subroutine loads_read_file(ld, path, p0, alpha, beta, t0, npart, err)
        type(loads_type), intent(inout) :: ld
        character(len=*), intent(in) :: path
        real(dp), intent(in) :: p0, alpha, beta, t0
        integer, intent(in) :: npart
        type(error_type), intent(inout) :: err
        character(len=8) :: mg
        integer(i4) :: version, n
        integer(i8) :: fsize
        integer(i4), allocatable :: user(:)
        real(dp), allocatable :: dir(:, :), area(:)
        integer :: u, ios
        open(newunit=u, file=path, access='stream', form='unformatted', status='old', &
            action='read', iostat=ios)
        if (ios /= 0) then
            call raise(err, err_input, 'cannot open the load file ' // path)
            return
        end if
        inquire(unit=u, size=fsize)
        read(u, iostat=ios) mg, version, n
        if (ios /= 0 .or. mg /= 'HIDEML01' .or. version /= 1 .or. n < 1 &
                .or. 16_i8 + 36_i8 * n /= fsize) then
            close(u)
            call raise(err, err_input, path // ' is not a hidem load file of version 1 ' &
                // '(or is truncated)')
            return
        end if
        allocate(user(n), dir(3, n), area(n))
        read(u, iostat=ios) user, dir, area
        close(u)
        if (ios /= 0) then
            call raise(err, err_input, path // ' is truncated')
            return
        end if
        call loads_set(ld, int(n), user, dir, area, p0, alpha, beta, t0, npart, err)
    end subroutine loads_read_file
end module hidem_loads
