!> Walls: infinite planes, finite convex polygons, cylinders and spheres, each with a prescribed
!! motion (translation velocity plus rotation about an axis through a centre).
!!
!! For contact a wall is a partner of infinite mass and radius: wall_contact gives the
!! overlap, the unit normal pointing from the wall to the particle, the contact point and
!! the wall's velocity there; the contact laws are the same as for particle pairs.
module hidem_walls
    use hidem_kinds, only: dp
    implicit none
    private

    public :: wall_type, wall_plane, wall_polygon, wall_cylinder, wall_sphere
    public :: wall_gap, wall_contact, wall_move, wall_velocity_at, wall_set_polygon
    public :: wall_polygon_ok, cross

    integer, parameter :: wall_plane = 1     !< infinite plane; particles on the +normal side
    integer, parameter :: wall_polygon = 2   !< finite planar convex polygon, both faces
    integer, parameter :: wall_cylinder = 3  !< cylinder about an axis, inside or outside
    integer, parameter :: wall_sphere = 4    !< sphere (a planet's core, or a container)

    type :: wall_type
        integer :: kind = 0
        integer :: mat = 0                    !< material index, 0 = rigid
        integer :: nv = 0                     !< polygon vertex count
        real(dp), allocatable :: v(:, :)      !< polygon vertices (3, nv), counter-clockwise about n
        real(dp) :: p(3) = 0.0_dp             !< plane point / cylinder axis point / polygon centroid [m]
        real(dp) :: n(3) = [0.0_dp, 0.0_dp, 1.0_dp] !< plane or polygon normal / cylinder axis (unit)
        real(dp) :: radius = 0.0_dp           !< cylinder or sphere radius [m]
        real(dp) :: half_length = 0.0_dp      !< cylinder half length about p (0: infinite) [m]
        logical :: inside = .true.            !< cylinder or sphere: particles inside
        real(dp) :: vel(3) = 0.0_dp           !< translation velocity [m/s]
        real(dp) :: omega(3) = 0.0_dp         !< angular velocity [rad/s]
        real(dp) :: center(3) = 0.0_dp        !< a point of the rotation axis [m]
        real(dp) :: force(3) = 0.0_dp         !< force of the particles on the wall [N]
        real(dp) :: torque(3) = 0.0_dp        !< their torque about center [N m]
        real(dp) :: disp = 0.0_dp             !< bound on how far any wall point moved since the last rebuild [m]
        real(dp) :: angle = 0.0_dp            !< total rotation angle [rad]
        real(dp) :: shift(3) = 0.0_dp         !< total translation [m]
    end type wall_type

contains

    !> Set a polygon's vertices; its centroid and unit normal (Newell) follow.
    subroutine wall_set_polygon(w, nv, v)
        type(wall_type), intent(inout) :: w
        integer, intent(in) :: nv
        real(dp), intent(in) :: v(3, nv)
        integer :: k, k2
        real(dp) :: nn(3)
        w%nv = nv
        if (allocated(w%v)) deallocate(w%v)
        allocate(w%v(3, nv))
        w%v = v
        w%p = sum(v, dim=2) / nv
        nn = 0.0_dp
        do k = 1, nv
            k2 = mod(k, nv) + 1
            nn(1) = nn(1) + (v(2, k) - v(2, k2)) * (v(3, k) + v(3, k2))
            nn(2) = nn(2) + (v(3, k) - v(3, k2)) * (v(1, k) + v(1, k2))
            nn(3) = nn(3) + (v(1, k) - v(1, k2)) * (v(2, k) + v(2, k2))
        end do
        w%n = nn / max(norm2(nn), tiny(1.0_dp))
    end subroutine wall_set_polygon

    !> True when the polygon has >= 3 vertices, an area above (tol * size)^2, lies in its
    !! plane to tol * size and is convex (every vertex on the inner side of every edge,
    !! which also refuses self-intersecting stars); else msg says why.
    function wall_polygon_ok(w, tol, msg) result(ok)
        type(wall_type), intent(in) :: w
        real(dp), intent(in) :: tol
        character(len=*), intent(out) :: msg
        logical :: ok
        integer :: k, k2, q
        real(dp) :: size, e1(3), area2(3), side
        ok = .false.
        msg = ''
        if (w%nv < 3) then
            msg = 'a polygon needs at least 3 vertices'
            return
        end if
        size = 0.0_dp
        do k = 1, w%nv
            size = max(size, norm2(w%v(:, k) - w%p))
        end do
        if (size <= 0.0_dp) then
            msg = 'polygon vertices coincide (zero size)'
            return
        end if
        area2 = 0.0_dp
        do k = 1, w%nv
            k2 = mod(k, w%nv) + 1
            area2 = area2 + cross(w%v(:, k) - w%p, w%v(:, k2) - w%p)
        end do
        if (norm2(area2) <= (tol * size)**2 .or. norm2(area2) <= 1.0e-12_dp * size**2) then
            ! no net area: on one line, or a loop whose parts wind in opposite senses
            side = 0.0_dp
            do k = 2, w%nv
                do q = k + 1, w%nv
                    side = max(side, norm2(cross(w%v(:, k) - w%v(:, 1), w%v(:, q) - w%v(:, 1))))
                end do
            end do
            if (side > (tol * size)**2 .and. side > 1.0e-12_dp * size**2) then
                msg = 'polygon vertices: the outline crosses itself (give the vertices ' &
                    // 'in order around the polygon)'
            else
                msg = 'polygon vertices are collinear: a polygon needs an area'
            end if
            return
        end if
        do k = 1, w%nv
            if (abs(dot_product(w%v(:, k) - w%p, w%n)) > tol * size) then
                msg = 'polygon vertices are not in one plane'
                return
            end if
            k2 = mod(k, w%nv) + 1
            e1 = w%v(:, k2) - w%v(:, k)
            if (norm2(e1) <= tol * size) then
                msg = 'polygon has a repeated vertex (zero-length edge)'
                return
            end if
            do q = 1, w%nv
                if (q == k .or. q == k2) cycle
                side = dot_product(cross(e1, w%v(:, q) - w%v(:, k)), w%n)
                if (side < -tol * size**2) then
                    msg = 'polygon is not convex (or its vertices are not in order around it)'
                    return
                end if
            end do
        end do
        ok = .true.
    end function wall_polygon_ok

    !> The cross product a x b.
    pure function cross(a, b) result(c)
        real(dp), intent(in) :: a(3), b(3)
        real(dp) :: c(3)
        c(1) = a(2) * b(3) - a(3) * b(2)
        c(2) = a(3) * b(1) - a(1) * b(3)
        c(3) = a(1) * b(2) - a(2) * b(1)
    end function cross

    !> Gap between a sphere (centre x, radius r) and the wall: distance of the surfaces,
    !! negative when they overlap. huge when the sphere is beyond a finite wall's reach.
    function wall_gap(w, x, r) result(gap)
        type(wall_type), intent(in) :: w
        real(dp), intent(in) :: x(3), r
        real(dp) :: gap, delta, nrm(3), cp(3)
        logical :: hit
        call wall_contact(w, x, r, hit, delta, nrm, cp)
        if (hit) then
            gap = -delta
        else
            gap = huge(1.0_dp)
        end if
    end function wall_gap

    !> Geometry of a sphere against the wall. hit is false only when the sphere cannot
    !! touch the wall at all (behind a cylinder's end, or a degenerate direction).
    !! delta: overlap (negative = gap) [m]; nrm: unit normal from the wall to the
    !! sphere centre; cp: contact point on the wall surface [m].
    pure subroutine wall_contact(w, x, r, hit, delta, nrm, cp)
        type(wall_type), intent(in) :: w
        real(dp), intent(in) :: x(3), r
        logical, intent(out) :: hit
        real(dp), intent(out) :: delta, nrm(3), cp(3)
        real(dp) :: d, rho(3), s, q(3), dist
        hit = .true.
        select case (w%kind)
        case (wall_plane)
            d = dot_product(x - w%p, w%n)
            delta = r - d
            nrm = w%n
            cp = x - d * w%n
        case (wall_polygon)
            call polygon_closest(w, x, cp)
            q = x - cp
            dist = norm2(q)
            if (dist > 0.0_dp) then
                nrm = q / dist
            else
                nrm = w%n
            end if
            delta = r - dist
        case (wall_cylinder)
            s = dot_product(x - w%p, w%n)
            if (w%half_length > 0.0_dp .and. abs(s) > w%half_length) then
                hit = .false.
                delta = -huge(1.0_dp)
                nrm = w%n
                cp = x
                return
            end if
            rho = (x - w%p) - s * w%n
            dist = norm2(rho)
            if (dist <= 0.0_dp) then
                ! on the axis: every direction is as good; no contact for an inside drum
                hit = w%inside
                delta = r - w%radius
                nrm = [1.0_dp, 0.0_dp, 0.0_dp]
                nrm = nrm - dot_product(nrm, w%n) * w%n
                if (norm2(nrm) < 0.5_dp) nrm = [0.0_dp, 1.0_dp, 0.0_dp] - w%n(2) * w%n
                nrm = -nrm / norm2(nrm)
                cp = w%p + s * w%n - w%radius * nrm
                return
            end if
            rho = rho / dist
            cp = w%p + s * w%n + w%radius * rho
            if (w%inside) then
                delta = r - (w%radius - dist)
                nrm = -rho
            else
                delta = r - (dist - w%radius)
                nrm = rho
            end if
        case (wall_sphere)
            rho = x - w%p
            dist = norm2(rho)
            if (dist <= 0.0_dp) then
                hit = w%inside
                delta = r - w%radius
                nrm = [0.0_dp, 0.0_dp, 1.0_dp]
                cp = w%p - w%radius * nrm
                return
            end if
            rho = rho / dist
            cp = w%p + w%radius * rho
            if (w%inside) then
                delta = r - (w%radius - dist)
                nrm = -rho
            else
                delta = r - (dist - w%radius)
                nrm = rho
            end if
        case default
            hit = .false.
            delta = -huge(1.0_dp)
            nrm = 0.0_dp
            cp = x
        end select
    end subroutine wall_contact

    !> Closest point of a convex polygon to x.
    pure subroutine polygon_closest(w, x, cp)
        type(wall_type), intent(in) :: w
        real(dp), intent(in) :: x(3)
        real(dp), intent(out) :: cp(3)
        real(dp) :: q(3), e(3), t, best, c(3), d2
        integer :: k, k2
        logical :: inside
        q = x - dot_product(x - w%p, w%n) * w%n
        inside = .true.
        do k = 1, w%nv
            k2 = mod(k, w%nv) + 1
            if (dot_product(cross(w%v(:, k2) - w%v(:, k), q - w%v(:, k)), w%n) < 0.0_dp) then
                inside = .false.
                exit
            end if
        end do
        if (inside) then
            cp = q
            return
        end if
        best = huge(1.0_dp)
        cp = w%v(:, 1)
        do k = 1, w%nv
            k2 = mod(k, w%nv) + 1
            e = w%v(:, k2) - w%v(:, k)
            t = dot_product(x - w%v(:, k), e) / dot_product(e, e)
            t = min(1.0_dp, max(0.0_dp, t))
            c = w%v(:, k) + t * e
            d2 = sum((x - c)**2)
            if (d2 < best) then
                best = d2
                cp = c
            end if
        end do
    end subroutine polygon_closest

    !> Velocity of the wall material at point x [m/s].
    pure function wall_velocity_at(w, x) result(u)
        type(wall_type), intent(in) :: w
        real(dp), intent(in) :: x(3)
        real(dp) :: u(3)
        u = w%vel + cross(w%omega, x - w%center)
    end function wall_velocity_at

    !> Advance the wall by dt: translate, then rotate about the axis through center.
    !! lever bounds the distance from the axis of any point that matters (for disp).
    subroutine wall_move(w, dt, lever)
        type(wall_type), intent(inout) :: w
        real(dp), intent(in) :: dt, lever
        real(dp) :: th, a(3), rot(3, 3), c, s
        integer :: k
        if (any(w%vel /= 0.0_dp)) then
            w%p = w%p + w%vel * dt
            w%center = w%center + w%vel * dt
            if (w%kind == wall_polygon) then
                do k = 1, w%nv
                    w%v(:, k) = w%v(:, k) + w%vel * dt
                end do
            end if
            w%shift = w%shift + w%vel * dt
            w%disp = w%disp + norm2(w%vel) * dt
        end if
        th = norm2(w%omega) * dt
        if (th > 0.0_dp) then
            a = w%omega / norm2(w%omega)
            c = cos(th)
            s = sin(th)
            rot = rotation(a, c, s)
            w%p = w%center + matmul(rot, w%p - w%center)
            w%n = matmul(rot, w%n)
            w%n = w%n / norm2(w%n)
            if (w%kind == wall_polygon) then
                do k = 1, w%nv
                    w%v(:, k) = w%center + matmul(rot, w%v(:, k) - w%center)
                end do
            end if
            w%angle = w%angle + th
            w%disp = w%disp + th * lever
        end if
    end subroutine wall_move

    pure function rotation(a, c, s) result(r)
        real(dp), intent(in) :: a(3), c, s
        real(dp) :: r(3, 3), t
        t = 1.0_dp - c
        r(1, 1) = c + a(1) * a(1) * t
        r(1, 2) = a(1) * a(2) * t - a(3) * s
        r(1, 3) = a(1) * a(3) * t + a(2) * s
        r(2, 1) = a(2) * a(1) * t + a(3) * s
        r(2, 2) = c + a(2) * a(2) * t
        r(2, 3) = a(2) * a(3) * t - a(1) * s
        r(3, 1) = a(3) * a(1) * t - a(2) * s
        r(3, 2) = a(3) * a(2) * t + a(1) * s
        r(3, 3) = c + a(3) * a(3) * t
    end function rotation
end module hidem_walls
