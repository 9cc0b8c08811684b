!> Periodic boundaries on any of x, y, z, and Lees-Edwards sliding images for homogeneous
!! shear (flow along x, gradient along y).
!!
!! A periodic image is a halo copy shifted by the box vector, made where the division
!! makes its halos (hidem_division: division_plan lists, beside each halo entry, the
!! image's shift code; halo_gather and buffer_gather add the shift) so the cards, the
!! force phase and the boundary message that returns the images' forces to their owners
!! are those of the division (an undivided periodic run is one region whose halo is its
!! images). Invariants:
!!   - the box is at least 2 (2 r_max + skin) across each periodic axis, so a particle
!!     meets at most one copy of any other (never its own image) and a pair is one card,
!!     keyed by its partner as any other: its history crosses the face with it;
!!   - positions are wrapped into [lo, hi) at every candidate rebuild (periodic_wrap),
!!     before the spatial sort and the division; between rebuilds a particle is outside
!!     by less than the skin. img(:, u) counts the box lengths added to the particle of
!!     user index u (unwrapped position = position + img L on each axis);
!!   - shift code c = (sx + 1) + 3 (sy + 1) + 9 (sz + 1), sk in {-1, 0, 1}; 13 = none;
!!   - Lees-Edwards: the image across the y faces (sy = +-1) is displaced along x by
!!     sy * offset, offset = rate L_y t (taken back into [-L_x/2, L_x/2] at each
!!     rebuild, when the images are listed anew: then the x shifts sx in {-1, 0, 1}
!!     reach every image of a y crossing within the halo), and moves faster along x by
!!     sy * rate L_y; a particle that leaves through a y face re-enters with its x
!!     position and x velocity remapped by the same offsets (periodic_wrap, its
!!     kinetic energy change booked as boundary work, as is the work of the images'
!!     forces, periodic_image_work).
module hidem_periodic
    use hidem_kinds, only: dp, i4, i1, i8
    use hidem_errors, only: error_type, raise, err_input
    use hidem_walls, only: wall_type, wall_plane, wall_polygon, wall_sphere
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    implicit none
    private

    public :: periodic_type, periodic_set, periodic_set_shear, periodic_check
    public :: periodic_wrap, periodic_images, periodic_shift, periodic_advance
    public :: periodic_image_work, periodic_grow, no_shift, periodic_min_image
    public :: periodic_view

    integer, parameter :: no_shift = 13

    type :: periodic_type
        logical :: on = .false.                  !< any axis periodic
        logical :: axis(3) = .false.             !< periodic axes
        real(dp) :: lo(3) = 0.0_dp, hi(3) = 0.0_dp !< the box [m]
        real(dp) :: length(3) = 0.0_dp           !< hi - lo on periodic axes [m]
        logical :: le = .false.                  !< Lees-Edwards images
        real(dp) :: rate = 0.0_dp                !< shear rate d u_x / d y [1/s]
        real(dp) :: offset = 0.0_dp              !< x displacement of the +y image [m]
        real(dp) :: drift = 0.0_dp               !< offset change since the last rebuild [m]
        integer(i4), allocatable :: img(:, :)    !< (3, n) image counts by user index
    end type periodic_type

contains

    !> Periodic axes axis and the box [lo, hi] [m] (its extent on the other axes is not
    !! used). No axis periodic switches the feature off. Refused (state unchanged) for a
    !! box that is not finite with lo < hi on a periodic axis.
    subroutine periodic_set(per, axis, lo, hi, err)
        type(periodic_type), intent(inout) :: per
        logical, intent(in) :: axis(3)
        real(dp), intent(in) :: lo(3), hi(3)
        type(error_type), intent(inout) :: err
        character(len=300) :: m
        integer :: k
        character(len=1), parameter :: names(3) = ['x', 'y', 'z']
        do k = 1, 3
            if (.not. axis(k)) cycle
            if (.not. (ieee_is_finite(lo(k)) .and. ieee_is_finite(hi(k)) &
                    .and. hi(k) > lo(k))) then
                write(m, '(a,a,a,es12.5,a,es12.5,a)') 'periodic box along ', names(k), &
                    ': lo = ', lo(k), ' m, hi = ', hi(k), ' m must be finite with lo < hi'
                call raise(err, err_input, m)
                return
            end if
        end do
        if (per%le .and. .not. (axis(1) .and. axis(2))) then
            call raise(err, err_input, 'Lees-Edwards shear is set: x and y must stay ' &
                // 'periodic (set the shear rate to 0 first)')
            return
        end if
        per%axis = axis
        per%on = any(axis)
        per%lo = merge(lo, 0.0_dp, axis)
        per%hi = merge(hi, 0.0_dp, axis)
        per%length = per%hi - per%lo
        if (.not. per%on .and. allocated(per%img)) deallocate(per%img)
    end subroutine periodic_set

    !> Lees-Edwards shear at rate [1/s] (flow along x, gradient along y; both axes must be
    !! periodic); 0 switches the sliding images off. The offset starts at 0.
    subroutine periodic_set_shear(per, rate, err)
        type(periodic_type), intent(inout) :: per
        real(dp), intent(in) :: rate
        type(error_type), intent(inout) :: err
        character(len=200) :: m
        if (.not. ieee_is_finite(rate)) then
            write(m, '(a,es12.5,a)') 'shear rate = ', rate, ' 1/s must be finite'
            call raise(err, err_input, m)
            return
        end if
        if (rate /= 0.0_dp .and. .not. (per%axis(1) .and. per%axis(2))) then
            call raise(err, err_input, 'Lees-Edwards shear (flow along x, gradient along ' &
                // 'y) needs x and y periodic; the periodic axes are ' // axes_text(per%axis))
            return
        end if
        if (rate == 0.0_dp) then
            per%le = .false.
            per%rate = 0.0_dp
            per%offset = 0.0_dp
            per%drift = 0.0_dp
        else
            if (.not. per%le) per%offset = 0.0_dp
            per%le = .true.
            per%rate = rate
        end if
    end subroutine periodic_set_shear

    function axes_text(axis) result(t)
        logical, intent(in) :: axis(3)
        character(len=8) :: t
        character(len=1), parameter :: names(3) = ['x', 'y', 'z']
        integer :: k
        t = ''
        do k = 1, 3
            if (axis(k)) t = trim(t) // names(k)
        end do
        if (t == '') t = 'none'
    end function axes_text

    !> Before a run: each periodic axis at least 2 (2 rmax + skin) across (rmax [m],
    !! skin [m]), and no wall reaching through a periodic face.
    subroutine periodic_check(per, rmax, skin, walls, nwall, err)
        type(periodic_type), intent(in) :: per
        real(dp), intent(in) :: rmax, skin
        integer, intent(in) :: nwall
        type(wall_type), intent(in) :: walls(:)
        type(error_type), intent(inout) :: err
        character(len=400) :: m
        character(len=1), parameter :: names(3) = ['x', 'y', 'z']
        integer :: k, w
        real(dp) :: need
        if (.not. per%on) return
        need = 2.0_dp * (2.0_dp * rmax + skin)
        do k = 1, 3
            if (.not. per%axis(k)) cycle
            if (per%length(k) < need) then
                write(m, '(a,a,a,es12.5,a,a,es12.5,a,es12.5,a,es12.5,a)') 'periodic box along ', &
                    names(k), ' is ', per%length(k), ' m across, thinner than 2 (2 r_max + ', &
                    'skin) = ', need, ' m (r_max = ', rmax, ' m, skin = ', skin, &
                    ' m): enlarge the box or reduce the skin'
                call raise(err, err_input, m)
                return
            end if
        end do
        do w = 1, nwall
            do k = 1, 3
                if (.not. per%axis(k)) cycle
                select case (walls(w)%kind)
                case (wall_plane)
                    if (walls(w)%n(k) == 0.0_dp) cycle
                case (wall_polygon)
                    if (minval(walls(w)%v(k, 1:walls(w)%nv)) >= per%lo(k) .and. &
                        maxval(walls(w)%v(k, 1:walls(w)%nv)) < per%hi(k)) cycle
                case (wall_sphere)
                    if (walls(w)%p(k) - walls(w)%radius >= per%lo(k) .and. &
                        walls(w)%p(k) + walls(w)%radius < per%hi(k)) cycle
                case default
                    cycle
                end select
                write(m, '(a,i0,a,a,a)') 'wall ', w - 1, ' cuts the periodic faces along ', &
                    names(k), ' (a plane must be parallel to a periodic axis, a polygon or ' &
                    // 'sphere inside the box along it)'
                call raise(err, err_input, m)
                return
            end do
        end do
    end subroutine periodic_check

    !> Make img hold the image counts of n particles (new ones zero).
    subroutine periodic_grow(per, n, stat)
        type(periodic_type), intent(inout) :: per
        integer, intent(in) :: n
        integer, intent(out) :: stat
        integer(i4), allocatable :: t(:, :)
        integer :: m
        stat = 0
        if (allocated(per%img)) then
            if (size(per%img, 2) >= n) return
            m = size(per%img, 2)
            allocate(t(3, max(n, 2 * m)), stat=stat)
            if (stat /= 0) return
            t = 0
            t(:, 1:m) = per%img
            call move_alloc(t, per%img)
        else
            allocate(per%img(3, max(n, 1)), stat=stat)
            if (stat /= 0) return
            per%img = 0
        end if
    end subroutine periodic_grow

    !> Wrap positions pos(3, n) into the box (y first: with Lees-Edwards a y crossing
    !! remaps x and the x velocity), counting the images by user index uidx; de: the
    !! energy the wrap added [J] (masses mass [kg]): the kinetic energy of the velocity
    !! remap and the potential energy of the shift in uniform gravity g [m/s^2].
    subroutine periodic_wrap(per, n, pos, vel, mass, uidx, g, de, stat)
        type(periodic_type), intent(inout) :: per
        integer, intent(in) :: n
        real(dp), intent(inout) :: pos(3, *), vel(3, *)
        real(dp), intent(in) :: mass(*), g(3)
        integer(i4), intent(in) :: uidx(*)
        real(dp), intent(out) :: de
        integer, intent(out) :: stat
        integer :: i, u, q(3)
        real(dp) :: v0, x0(3)
        de = 0.0_dp
        call periodic_grow(per, n, stat)
        if (stat /= 0) return
        if (per%le) then
            ! the images are listed anew: the offset back into [-L_x/2, L_x/2] (from
            ! [0, L_x) an image across the lower y face of a particle near the lower x
            ! face needed sx = 2 once the offset came within the halo of L_x: its
            ! contacts with particles near the upper x face were missed)
            per%offset = per%offset - per%length(1) * anint(per%offset / per%length(1))
            per%drift = 0.0_dp
        end if
        do i = 1, n
            x0 = pos(:, i)
            v0 = vel(1, i)
            call periodic_view(per, pos(:, i), vel(:, i), q)
            if (all(q == 0)) cycle
            u = uidx(i)
            per%img(:, u) = per%img(:, u) + q
            if (per%le) de = de + 0.5_dp * mass(i) * (vel(1, i)**2 - v0**2)
            de = de - mass(i) * dot_product(g, pos(:, i) - x0)
        end do
    end subroutine periodic_wrap

    !> A particle at x [m] with velocity v [m/s] as the next wrap leaves it: x inside the
    !! box, q(3) the box lengths taken off, v(1) remapped across the y faces (Lees-Edwards).
    !! periodic_wrap applies it; a reader of the state between rebuilds sees it (so the
    !! positions a user reads are inside the box).
    pure subroutine periodic_view(per, x, v, q)
        type(periodic_type), intent(in) :: per
        real(dp), intent(inout) :: x(3), v(3)
        integer, intent(out) :: q(3)
        integer :: k, ax
        integer, parameter :: order(3) = [2, 1, 3]
        real(dp) :: r
        q = 0
        do k = 1, 3
            ax = order(k)
            if (.not. per%axis(ax)) cycle
            if (x(ax) >= per%lo(ax) .and. x(ax) < per%hi(ax)) cycle
            r = floor((x(ax) - per%lo(ax)) / per%length(ax))
            x(ax) = x(ax) - r * per%length(ax)
            ! rounding can leave it on hi
            if (x(ax) >= per%hi(ax)) then
                x(ax) = x(ax) - per%length(ax)
                r = r + 1.0_dp
            end if
            if (x(ax) < per%lo(ax)) x(ax) = per%lo(ax)
            q(ax) = int(r)
            if (ax == 2 .and. per%le) then
                x(1) = x(1) - r * per%offset
                v(1) = v(1) - r * per%rate * per%length(2)
            end if
        end do
    end subroutine periodic_view

    !> The displacement dx [m] and velocity offset dv [m/s] of the image of shift code c.
    pure subroutine periodic_shift(per, c, dx, dv)
        type(periodic_type), intent(in) :: per
        integer, intent(in) :: c
        real(dp), intent(out) :: dx(3), dv(3)
        integer :: s(3)
        s = [mod(c, 3) - 1, mod(c / 3, 3) - 1, c / 9 - 1]
        dx = real(s, dp) * per%length
        dv = 0.0_dp
        if (per%le .and. s(2) /= 0) then
            dx(1) = dx(1) + real(s(2), dp) * per%offset
            dv(1) = real(s(2), dp) * per%rate * per%length(2)
        end if
    end subroutine periodic_shift

    !> The images of a particle at x [m] that lie within reach [m] of the box on every
    !! periodic axis: m of them, shift codes code(1:m), positions xs(:, 1:m).
    pure subroutine periodic_images(per, x, reach, m, code, xs)
        type(periodic_type), intent(in) :: per
        real(dp), intent(in) :: x(3), reach
        integer, intent(out) :: m
        integer, intent(out) :: code(26)
        real(dp), intent(out) :: xs(3, 26)
        integer :: c, k, s(3)
        real(dp) :: dx(3), dv(3), y(3), d
        logical :: ok
        m = 0
        do c = 0, 26
            if (c == no_shift) cycle
            s = [mod(c, 3) - 1, mod(c / 3, 3) - 1, c / 9 - 1]
            if (any(s /= 0 .and. .not. per%axis)) cycle
            call periodic_shift(per, c, dx, dv)
            y = x + dx
            ok = .true.
            do k = 1, 3
                if (.not. per%axis(k)) cycle
                d = max(per%lo(k) - y(k), 0.0_dp, y(k) - per%hi(k))
                ok = ok .and. d < reach
            end do
            if (.not. ok) cycle
            m = m + 1
            code(m) = c
            xs(:, m) = y
        end do
    end subroutine periodic_images

    !> The nearest image: d = x_i - x_j [m] becomes x_i minus the nearest periodic image
    !! of j, whose velocity is v_j + dv [m/s] (Lees-Edwards; dv = 0 otherwise).
    pure subroutine periodic_min_image(per, d, dv)
        type(periodic_type), intent(in) :: per
        real(dp), intent(inout) :: d(3)
        real(dp), intent(out) :: dv(3)
        real(dp) :: s
        integer :: k
        dv = 0.0_dp
        if (per%axis(2)) then
            s = anint(d(2) / per%length(2))
            d(2) = d(2) - s * per%length(2)
            if (per%le) then
                d(1) = d(1) - s * per%offset
                dv(1) = s * per%rate * per%length(2)
            end if
        end if
        do k = 1, 3, 2
            if (.not. per%axis(k)) cycle
            d(k) = d(k) - anint(d(k) / per%length(k)) * per%length(k)
        end do
    end subroutine periodic_min_image

    !> Lees-Edwards: the images slide on by rate L_y dt [m] over a step of dt [s].
    subroutine periodic_advance(per, dt)
        type(periodic_type), intent(inout) :: per
        real(dp), intent(in) :: dt
        real(dp) :: d
        if (.not. per%le) return
        d = per%rate * per%length(2) * dt
        per%offset = per%offset + d
        per%drift = per%drift + abs(d)
    end subroutine periodic_advance

    !> Work [J] done by the sliding images over a step of dt [s]: their forces f(3, m)
    !! (shift codes code(1:m), each the force on an image moving dv faster than its
    !! owner) times -dv dt.
    pure function periodic_image_work(per, m, code, f, dt) result(w)
        type(periodic_type), intent(in) :: per
        integer, intent(in) :: m
        integer(i1), intent(in) :: code(*)
        real(dp), intent(in) :: f(3, *), dt
        real(dp) :: w, dx(3), dv(3)
        integer :: k
        w = 0.0_dp
        if (.not. per%le) return
        do k = 1, m
            if (code(k) == no_shift) cycle
            call periodic_shift(per, int(code(k)), dx, dv)
            w = w - dt * (f(1, k) * dv(1))
        end do
    end function periodic_image_work
end module hidem_periodic
