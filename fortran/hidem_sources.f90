!> Driven regions (issue 20): regions of space (box, cylinder, spherical cap, band about
!! a great circle) in which every particle whose centre lies inside has its velocity
!! imposed by a field (constant, or radial from a centre at a speed), HiDEM's kind of
!! source and sink of material (the shell's ridge and subduction zone).
!!
!! A driven particle is marked p%fixed = fixed_driven (2): the integrator then keeps its
!! velocity and only drifts it, like a particle prescribed by the user (fixed = 1), and
!! its partners see it as of infinite mass. Its contact forces on the others are kept.
!! The membership is decided once per step, after the force phase and before the second
!! half kick (driven_update with half = .true.), from the positions at the whole step, and
!! at the start of every run (half = .false.), where a field changed between chunks
!! takes effect.
!!
!! Energy (the ledger's e_driven entry, docs/sources.md): the kinetic, rotational and
!! potential energy of a particle leave the free particles' sums when it enters a region
!! and come back when it leaves; the change is booked as work of the regions at that
!! moment (with the whole-step velocity the integrator's energy sum would give it), and
!! the work a driven particle does on its partners while driven, - dt F . v per step, is
!! booked by the integrator's loop (kicks_range's wdrive).
!!
!! Cost: a scene without regions never calls this module (sim%src%nd == 0). With
!! regions, each candidate rebuild lists the particles that can reach a region before
!! the next rebuild (centre within one skin of it at the rebuild: no particle moves more
!! than half a skin between rebuilds), and a step tests only those.
module hidem_sources
    use hidem_kinds, only: dp, i1, i4, i8, pi
    use hidem_errors, only: error_type, raise, err_input, err_memory
    use hidem_particles, only: particles_type
    use hidem_integrator, only: body_force_type
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    implicit none
    private

    public :: sources_type, driven_type, driven_add, driven_set_velocity, driven_update
    public :: driven_depth, driven_field, sources_pack, sources_unpack, sources_sizes
    public :: sources_free, driven_count, sink_type, source_type, check_geometry
    public :: rng_seed, rng_uniform, source_target, source_due, sources_any, region_depth
    public :: source_next_radius, source_set_sizes

    !> size distributions of a source's particles (source_type%dist)
    integer, parameter, public :: size_uniform = 1, size_volume = 2, size_lognormal = 3, &
        size_discrete = 4
    !> the most radii of a discrete size distribution
    integer, parameter, public :: max_sizes = 16
    !> marks the size distributions' block at the end of the checkpoint section
    integer(i4), parameter :: sizes_tag = 7001_i4

    !> region shapes
    integer, parameter, public :: shape_box = 1, shape_cylinder = 2, shape_cap = 3, &
        shape_band = 4
    !> velocity fields
    integer, parameter, public :: drive_constant = 1, drive_radial = 2
    !> p%fixed of a driven particle
    integer(i1), parameter, public :: fixed_driven = 2_i1
    !> geometry values per region (g below)
    integer, parameter, public :: n_geo = 13
    !> reals of a region in the checkpoint: geometry, velocity, speed, centre, edge
    integer, parameter :: n_rpack = n_geo + 8

    !> One driven region. Geometry g [m, rad] by shape:
    !!   box:      g(1:3) lower corner, g(4:6) upper corner
    !!   cylinder: g(1:3) centre, g(4:6) unit axis, g(7) radius, g(8) half length
    !!   cap:      g(1:3) sphere centre, g(4:6) unit axis, g(7) half angle, g(8) outer
    !!             radius, g(9) depth (radial extent inwards from the outer radius)
    !!   band:     g(1:3) sphere centre, g(4:6) unit normal of the great circle's plane,
    !!             g(7) width (|n . (x - c)| <= width / 2), g(8) outer radius, g(9) depth,
    !!             g(10:12) unit direction in the plane the arc is centred on, g(13) half
    !!             arc [rad] (>= pi: the whole circle)
    type :: driven_type
        integer :: shape = 0
        real(dp) :: g(n_geo) = 0.0_dp
        integer :: mode = drive_constant
        real(dp) :: vel(3) = 0.0_dp        !< constant field [m/s]
        real(dp) :: speed = 0.0_dp         !< radial field: speed, > 0 outwards [m/s]
        real(dp) :: vc(3) = 0.0_dp         !< radial field: its centre [m]
        real(dp) :: edge = 0.0_dp          !< smooth edge: width over which the field ramps up [m]
    end type driven_type

    !> A sink: particles whose centre is in its region are removed (at the next
    !! candidate rebuild, which the step asks for as soon as one is in it); their mass
    !! may be handed to a source (recycle_to > 0).
    type :: sink_type
        integer :: shape = 0
        real(dp) :: g(n_geo) = 0.0_dp
        integer :: recycle_to = 0              !< source that gets the removed mass (0: none)
        integer(i8) :: removed = 0             !< particles removed so far
        real(dp) :: removed_mass = 0.0_dp      !< their mass [kg]
    end type sink_type

    !> A source: inserts particles of radius uniform in [rmin, rmax] [m] at random places
    !! of its region (never overlapping a particle or a wall), at a mass rate [kg/s]
    !! (mode 1) or a count over [start, stop] (mode 2), plus the mass sinks recycle to it.
    type :: source_type
        integer :: shape = 0
        real(dp) :: g(n_geo) = 0.0_dp
        integer :: mode = 1
        integer :: mat = 1
        integer :: tries = 100                 !< places tried per particle and attempt
        real(dp) :: rate = 0.0_dp              !< mode 1 [kg/s]
        real(dp) :: count = 0.0_dp             !< mode 2: particles over [start, stop]
        real(dp) :: rmin = 0.0_dp, rmax = 0.0_dp, density = 0.0_dp
        real(dp) :: vel(3) = 0.0_dp            !< velocity of the inserted particles [m/s]
        real(dp) :: start = 0.0_dp, stop = 0.0_dp   !< [s]
        integer(i4) :: s1 = 1, s2 = 1          !< the random stream (L'Ecuyer 1988)
        integer(i8) :: inserted = 0
        integer(i8) :: failed = 0              !< attempts that found no room
        real(dp) :: inserted_mass = 0.0_dp, recycled_mass = 0.0_dp   !< [kg]
        real(dp) :: next_r = 0.0_dp            !< radius of the next particle [m]
        !> size distribution: size_uniform (radius uniform in [rmin, rmax]), size_volume
        !! (volume uniform in [rmin^3, rmax^3]), size_lognormal (ln r normal, median
        !! dpar(1) [m], deviation dpar(2), truncated to [rmin, rmax] by drawing again),
        !! size_discrete (radius lr(k) with probability by number lp(k) - lp(k-1))
        integer :: dist = size_uniform
        real(dp) :: dpar(2) = 0.0_dp
        integer :: nlist = 0
        real(dp) :: lr(max_sizes) = 0.0_dp, lp(max_sizes) = 0.0_dp
    end type source_type

    !> The driven regions, sinks and sources of a simulation, and the particles near them.
    type :: sources_type
        integer :: nd = 0
        type(driven_type), allocatable :: d(:)
        integer :: nsink = 0, nsrc = 0
        type(sink_type), allocatable :: sinks(:)
        type(source_type), allocatable :: srcs(:)
        logical :: sink_due = .false.          !< a particle is in a sink: rebuild
        integer(i8) :: last_attempt = -1000000000_i8  !< step of the last insertion attempt
        integer(i8) :: every = 20              !< steps between insertion attempts
        integer(i4) :: next_id = 0             !< id of the next inserted particle (0: unset)
        integer(i4), allocatable :: near(:)  !< particles that may be inside before the next rebuild
        integer :: nnear = 0
        integer(i8) :: near_at = -1          !< the rebuild count the list was made at (-1: none)
        integer :: near_n = -1               !< the particle count it was made for
    end type sources_type

contains

    !> Number of driven regions.
    pure function driven_count(src) result(k)
        type(sources_type), intent(in) :: src
        integer :: k
        k = src%nd
    end function driven_count

    !> Free every region and list.
    subroutine sources_free(src)
        type(sources_type), intent(inout) :: src
        if (allocated(src%d)) deallocate(src%d)
        if (allocated(src%sinks)) deallocate(src%sinks)
        if (allocated(src%srcs)) deallocate(src%srcs)
        src%nsink = 0
        src%nsrc = 0
        src%sink_due = .false.
        src%last_attempt = -1000000000_i8
        src%next_id = 0
        if (allocated(src%near)) deallocate(src%near)
        src%nd = 0
        src%nnear = 0
        src%near_at = -1
        src%near_n = -1
    end subroutine sources_free

    !> Add a driven region (shape, geometry g(n_geo) as in driven_type), with its field:
    !! mode drive_constant (vel [m/s]) or drive_radial (speed [m/s], > 0 outwards from
    !! centre vc [m]); edge [m] >= 0 (0: sharp). Checked first; refused with nothing
    !! changed. k: the new region's index.
    subroutine driven_add(src, shape, g, mode, vel, speed, vc, edge, k, err)
        type(sources_type), intent(inout) :: src
        integer, intent(in) :: shape, mode
        real(dp), intent(in) :: g(n_geo), vel(3), speed, vc(3), edge
        integer, intent(out) :: k
        type(error_type), intent(inout) :: err
        type(driven_type) :: d
        type(driven_type), allocatable :: t(:)
        integer :: stat
        k = 0
        call check_geometry(shape, g, err)
        if (err%code /= 0) return
        d%shape = shape
        d%g = g
        if (shape /= shape_box) d%g(4:6) = g(4:6) / norm2(g(4:6))
        if (shape == shape_band .and. g(13) < pi) then
            ! the arc's centre direction, made exactly normal to the plane
            d%g(10:12) = g(10:12) - dot_product(g(10:12), d%g(4:6)) * d%g(4:6)
            d%g(10:12) = d%g(10:12) / norm2(d%g(10:12))
        end if
        if (.not. (ieee_is_finite(edge) .and. edge >= 0.0_dp)) then
            call raise(err, err_input, 'driven region: edge must be finite and >= 0 m')
            return
        end if
        d%edge = edge
        call set_field(d, mode, vel, speed, vc, err)
        if (err%code /= 0) return
        allocate(t(src%nd + 1), stat=stat)
        if (stat /= 0) then
            call raise(err, err_memory, 'cannot allocate the driven regions')
            return
        end if
        if (src%nd > 0) t(1:src%nd) = src%d(1:src%nd)
        t(src%nd + 1) = d
        call move_alloc(t, src%d)
        src%nd = src%nd + 1
        k = src%nd
        src%near_at = -1
    end subroutine driven_add

    !> A new field for region k (between runs: it takes effect at the start of the next).
    subroutine driven_set_velocity(src, k, mode, vel, speed, vc, err)
        type(sources_type), intent(inout) :: src
        integer, intent(in) :: k, mode
        real(dp), intent(in) :: vel(3), speed, vc(3)
        type(error_type), intent(inout) :: err
        type(driven_type) :: d
        character(len=120) :: m
        if (k < 1 .or. k > src%nd) then
            write(m, '(a,i0,a,i0,a)') 'driven region ', k, ' does not exist (there are ', &
                src%nd, ')'
            call raise(err, err_input, m)
            return
        end if
        d = src%d(k)
        call set_field(d, mode, vel, speed, vc, err)
        if (err%code == 0) src%d(k) = d
    end subroutine driven_set_velocity

    subroutine set_field(d, mode, vel, speed, vc, err)
        type(driven_type), intent(inout) :: d
        integer, intent(in) :: mode
        real(dp), intent(in) :: vel(3), speed, vc(3)
        type(error_type), intent(inout) :: err
        select case (mode)
        case (drive_constant)
            if (.not. all(ieee_is_finite(vel))) then
                call raise(err, err_input, 'driven region: the velocity must be finite')
                return
            end if
        case (drive_radial)
            if (.not. (ieee_is_finite(speed) .and. all(ieee_is_finite(vc)))) then
                call raise(err, err_input, 'driven region: the radial speed and its centre ' &
                    // 'must be finite')
                return
            end if
        case default
            call raise(err, err_input, 'driven region: the velocity kind must be 1 ' &
                // '(constant) or 2 (radial)')
            return
        end select
        d%mode = mode
        d%vel = vel
        d%speed = speed
        d%vc = vc
    end subroutine set_field

    !> Whether any region, sink or source exists (the step's flag test).
    pure function sources_any(src) result(yes)
        type(sources_type), intent(in) :: src
        logical :: yes
        yes = src%nd + src%nsink + src%nsrc > 0
    end function sources_any

    !> Seed the random stream of a source from seed (>= 0).
    subroutine rng_seed(s, seed)
        type(source_type), intent(inout) :: s
        integer(i8), intent(in) :: seed
        real(dp) :: u
        integer :: k
        s%s1 = int(mod(seed, 2147483562_i8) + 1_i8, i4)
        s%s2 = int(mod(seed * 7_i8 + 12345_i8, 2147483398_i8) + 1_i8, i4)
        do k = 1, 8
            u = rng_uniform(s)
        end do
    end subroutine rng_seed

    !> The next number of the source's stream, uniform in (0, 1): L'Ecuyer's combined
    !! generator (CACM 31, 1988), period ~2.3e18, in 64-bit integers without overflow.
    function rng_uniform(s) result(u)
        type(source_type), intent(inout) :: s
        real(dp) :: u
        integer(i8) :: a, b, z
        a = mod(40014_i8 * s%s1, 2147483563_i8)
        b = mod(40692_i8 * s%s2, 2147483399_i8)
        s%s1 = int(a, i4)
        s%s2 = int(b, i4)
        z = a - b
        if (z < 1) z = z + 2147483562_i8
        u = real(z, dp) * 4.656613057391769e-10_dp
    end function rng_uniform

    !> The radius [m] of the source's next particle, drawn from its stream by its size
    !! distribution (size_uniform: one number, as before distributions existed).
    function source_next_radius(s) result(r)
        type(source_type), intent(inout) :: s
        real(dp) :: r, u1, u2, z
        integer :: k, t
        select case (s%dist)
        case (size_volume)
            r = (s%rmin**3 + (s%rmax**3 - s%rmin**3) * rng_uniform(s))**(1.0_dp / 3.0_dp)
        case (size_lognormal)
            r = s%dpar(1)
            if (s%dpar(2) > 0.0_dp) then
                ! Box-Muller; a draw outside [rmin, rmax] is drawn again (at most 1000
                ! times, then the median: the window holds the median, checked at set-up)
                do t = 1, 1000
                    u1 = rng_uniform(s)
                    u2 = rng_uniform(s)
                    z = sqrt(-2.0_dp * log(u1)) * cos(2.0_dp * pi * u2)
                    r = s%dpar(1) * exp(s%dpar(2) * z)
                    if (r >= s%rmin .and. r <= s%rmax) exit
                    r = s%dpar(1)
                end do
            end if
        case (size_discrete)
            u1 = rng_uniform(s)
            r = s%lr(s%nlist)
            do k = 1, s%nlist
                if (u1 <= s%lp(k)) then
                    r = s%lr(k)
                    exit
                end if
            end do
        case default
            r = s%rmin + (s%rmax - s%rmin) * rng_uniform(s)
        end select
    end function source_next_radius

    !> Give source s a size distribution (dist as in source_type; par: lognormal median
    !! [m] and deviation of ln r; radii(1:nl) [m] and fractions(1:nl) of a discrete one,
    !! by mass when by_mass, else by number), before it inserted anything; the next
    !! radius is drawn anew from its stream. rmin, rmax become the distribution's
    !! smallest and largest radius (lognormal: its truncation, given in s%rmin, s%rmax).
    !! Checked first; refused with s unchanged.
    subroutine source_set_sizes(s, dist, par, nl, radii, fractions, by_mass, err)
        type(source_type), intent(inout) :: s
        integer, intent(in) :: dist, nl
        real(dp), intent(in) :: par(2), radii(:), fractions(:)
        logical, intent(in) :: by_mass
        type(error_type), intent(inout) :: err
        type(source_type) :: z
        real(dp) :: w(max_sizes), tot
        character(len=200) :: m
        integer :: k
        m = ''
        if (s%inserted > 0 .or. s%failed > 0) then
            m = 'a size distribution is set before the source inserts anything'
        else if (dist < size_uniform .or. dist > size_discrete) then
            m = 'the size distribution must be 1 (uniform), 2 (volume), 3 (lognormal) or ' &
                // '4 (discrete)'
        else if (dist == size_lognormal) then
            if (.not. (ieee_is_finite(par(1)) .and. par(1) > 0.0_dp .and. &
                    ieee_is_finite(par(2)) .and. par(2) >= 0.0_dp)) then
                m = 'a lognormal needs a median > 0 m and a deviation >= 0, finite'
            else if (.not. (s%rmin <= par(1) .and. par(1) <= s%rmax)) then
                m = 'a lognormal''s truncation needs rmin <= median <= rmax'
            end if
        else if (dist == size_discrete) then
            if (nl < 1 .or. nl > max_sizes .or. size(radii) < nl .or. size(fractions) < nl) then
                write(m, '(a,i0,a,i0)') 'a discrete distribution needs 1 to ', max_sizes, &
                    ' radii, got ', nl
            else if (.not. (all(ieee_is_finite(radii(1:nl))) .and. all(radii(1:nl) > 0.0_dp))) &
                    then
                m = 'the radii of a discrete distribution must be finite and > 0 m'
            else if (.not. (all(ieee_is_finite(fractions(1:nl))) .and. &
                    all(fractions(1:nl) >= 0.0_dp) .and. sum(fractions(1:nl)) > 0.0_dp)) then
                m = 'the fractions of a discrete distribution must be finite, >= 0 and ' &
                    // 'not all 0'
            end if
        end if
        if (len_trim(m) > 0) then
            call raise(err, err_input, 'source: ' // trim(m))
            return
        end if
        z = s
        z%dist = dist
        z%dpar = 0.0_dp
        z%nlist = 0
        z%lr = 0.0_dp
        z%lp = 0.0_dp
        if (dist == size_lognormal) z%dpar = par
        if (dist == size_discrete) then
            z%nlist = nl
            z%lr(1:nl) = radii(1:nl)
            ! number probabilities: a mass fraction over the particle's mass
            w(1:nl) = fractions(1:nl)
            if (by_mass) w(1:nl) = w(1:nl) / radii(1:nl)**3
            tot = sum(w(1:nl))
            do k = 1, nl
                z%lp(k) = sum(w(1:k)) / tot
            end do
            z%lp(nl) = 1.0_dp
            z%rmin = minval(radii(1:nl))
            z%rmax = maxval(radii(1:nl))
        end if
        z%next_r = source_next_radius(z)
        s = z
    end subroutine source_set_sizes

    !> What source s should have inserted by time t: mass [kg] (mode 1, recycled mass
    !! included) or particles (mode 2).
    pure function source_target(s, t) result(x)
        type(source_type), intent(in) :: s
        real(dp), intent(in) :: t
        real(dp) :: x, te
        te = min(t, s%stop) - s%start
        x = 0.0_dp
        if (s%mode == 1) then
            if (te > 0.0_dp) x = s%rate * te
            x = x + s%recycled_mass
        else if (te > 0.0_dp) then
            x = s%count * te / (s%stop - s%start)
        end if
    end function source_target

    !> Whether source s owes at least its next particle at time t.
    pure function source_due(s, t) result(yes)
        type(source_type), intent(in) :: s
        real(dp), intent(in) :: t
        logical :: yes
        if (s%mode == 1) then
            yes = s%inserted_mass + (4.0_dp / 3.0_dp) * pi * s%next_r**3 * s%density &
                <= source_target(s, t)
        else
            yes = real(s%inserted + 1, dp) <= source_target(s, t)
        end if
    end function source_due

    subroutine check_geometry(shape, g, err)
        integer, intent(in) :: shape
        real(dp), intent(in) :: g(n_geo)
        type(error_type), intent(inout) :: err
        character(len=300) :: m
        m = ''
        if (.not. all(ieee_is_finite(g))) then
            m = 'its geometry must be finite'
        else
            select case (shape)
            case (shape_box)
                if (any(g(4:6) <= g(1:3))) m = 'a box needs hi > lo on every axis (zero size)'
            case (shape_cylinder)
                if (norm2(g(4:6)) <= 0.0_dp) then
                    m = 'a cylinder needs a nonzero axis'
                else if (g(7) <= 0.0_dp .or. g(8) <= 0.0_dp) then
                    m = 'a cylinder needs radius > 0 and half_length > 0 (zero size)'
                end if
            case (shape_cap, shape_band)
                if (norm2(g(4:6)) <= 0.0_dp) then
                    m = 'a cap or band needs a nonzero axis or normal'
                else if (g(8) <= 0.0_dp .or. g(9) <= 0.0_dp .or. g(9) > g(8)) then
                    write(m, '(a,es11.4,a,es11.4,a)') 'a cap or band needs outer_radius > 0 ' &
                        // 'and 0 < depth <= outer_radius (got outer_radius ', g(8), &
                        ' m, depth ', g(9), ' m)'
                else if (shape == shape_cap .and. (g(7) <= 0.0_dp .or. g(7) > pi)) then
                    m = 'a cap needs 0 < half_angle <= pi'
                else if (shape == shape_band .and. (g(7) <= 0.0_dp .or. g(7) > 2.0_dp * g(8))) &
                        then
                    write(m, '(a,es11.4,a,es11.4,a)') 'a band needs 0 < width <= 2 outer_radius ' &
                        // '(got width ', g(7), ' m, 2 outer_radius ', 2.0_dp * g(8), ' m)'
                else if (shape == shape_band .and. g(13) <= 0.0_dp) then
                    m = 'a band needs half_arc > 0'
                else if (shape == shape_band .and. g(13) < pi) then
                    if (norm2(g(10:12) - dot_product(g(10:12), g(4:6)) * g(4:6) &
                            / dot_product(g(4:6), g(4:6))) <= 1.0e-12_dp * norm2(g(10:12))) &
                        m = 'a band with half_arc < pi needs a direction along the circle ' &
                            // 'not parallel to its normal'
                end if
            case default
                m = 'the shape must be 1 (box), 2 (cylinder), 3 (cap) or 4 (band)'
            end select
        end if
        if (len_trim(m) > 0) call raise(err, err_input, 'driven region: ' // trim(m))
    end subroutine check_geometry

    !> Signed depth of x inside region d [m]: >= 0 inside (the centre is in the region,
    !! boundary included), < 0 outside, where minus it is never more than the distance
    !! of x to the region (so depth > -s finds every point within s of it).
    pure function driven_depth(d, x) result(s)
        type(driven_type), intent(in) :: d
        real(dp), intent(in) :: x(3)
        real(dp) :: s, r(3), a, rho, rr, phi, q(3), psi
        select case (d%shape)
        case (shape_box)
            s = min(minval(x - d%g(1:3)), minval(d%g(4:6) - x))
        case (shape_cylinder)
            r = x - d%g(1:3)
            a = dot_product(r, d%g(4:6))
            rho = norm2(r - a * d%g(4:6))
            s = min(d%g(7) - rho, d%g(8) - abs(a))
        case (shape_cap)
            r = x - d%g(1:3)
            rr = norm2(r)
            s = min(rr - (d%g(8) - d%g(9)), d%g(8) - rr)
            if (rr > 0.0_dp) then
                phi = acos(max(-1.0_dp, min(1.0_dp, dot_product(r, d%g(4:6)) / rr)))
                s = min(s, angular(rr, d%g(7) - phi))
            end if
        case (shape_band)
            r = x - d%g(1:3)
            rr = norm2(r)
            a = dot_product(r, d%g(4:6))
            s = min(rr - (d%g(8) - d%g(9)), d%g(8) - rr, 0.5_dp * d%g(7) - abs(a))
            if (d%g(13) < pi) then
                q = r - a * d%g(4:6)
                rho = norm2(q)
                if (rho > 0.0_dp) then
                    psi = acos(max(-1.0_dp, min(1.0_dp, dot_product(q, d%g(10:12)) / rho)))
                    s = min(s, angular(rho, d%g(13) - psi))
                else
                    s = min(s, 0.0_dp)
                end if
            end if
        case default
            s = -huge(1.0_dp)
        end select
    contains
        !> depth of a point at distance l from an axis, dang [rad] inside an angular limit
        pure function angular(l, dang) result(t)
            real(dp), intent(in) :: l, dang
            real(dp) :: t
            if (dang >= 0.5_dp * pi) then
                t = l
            else if (dang <= -0.5_dp * pi) then
                t = -l
            else
                t = l * sin(dang)
            end if
        end function angular
    end function driven_depth

    !> driven_depth of a sink's or source's region (shape, g) at x [m].
    pure function region_depth(shape, g, x) result(s)
        integer, intent(in) :: shape
        real(dp), intent(in) :: g(n_geo), x(3)
        real(dp) :: s
        type(driven_type) :: d
        d%shape = shape
        d%g = g
        s = driven_depth(d, x)
    end function region_depth

    !> The imposed velocity [m/s] at x, at depth s >= 0 inside region d (with a smooth
    !! edge, the field times smoothstep(s / edge)).
    pure function driven_field(d, x, s) result(v)
        type(driven_type), intent(in) :: d
        real(dp), intent(in) :: x(3), s
        real(dp) :: v(3), r(3), rr, t
        if (d%mode == drive_constant) then
            v = d%vel
        else
            r = x - d%vc
            rr = norm2(r)
            if (rr > 0.0_dp) then
                v = (d%speed / rr) * r
            else
                v = 0.0_dp
            end if
        end if
        if (d%edge > 0.0_dp) then
            if (s < d%edge) then
                t = s / d%edge
                v = (t * t * (3.0_dp - 2.0_dp * t)) * v
            end if
        end if
    end function driven_field

    !> Update which particles are driven and impose the field on them (see the module
    !! head). half: called between the force phase and the second half kick (velocities
    !! at the half step); .false.: at the start of a run (velocities at a whole step).
    !! nrebuild: the simulation's rebuild count (a new count, or a new particle count,
    !! makes the list of particles near the regions anew from p%pos0, margin skin [m]).
    !! ework: the energy the free particles gained from particles joining them minus
    !! what left them with particles entering a region [J].
    subroutine driven_update(src, p, bf, dt, skin, rotation, nrebuild, half, ework, err)
        type(sources_type), intent(inout) :: src
        type(particles_type), intent(inout) :: p
        type(body_force_type), intent(in) :: bf
        real(dp), intent(in) :: dt, skin
        logical, intent(in) :: rotation, half
        integer(i8), intent(in) :: nrebuild
        real(dp), intent(out) :: ework
        type(error_type), intent(inout) :: err
        integer :: k, i, r, hit
        real(dp) :: s, sbest
        ework = 0.0_dp
        if (src%nd == 0 .and. src%nsink == 0) return
        if (src%near_at /= nrebuild .or. src%near_n /= p%n) then
            call make_near(src, p, skin, err)
            if (err%code /= 0) return
            src%near_at = nrebuild
            src%near_n = p%n
        end if
        do k = 1, src%nnear
            i = src%near(k)
            if (p%fixed(i) == 1_i1) cycle
            ! a centre in a sink: the next step rebuilds, and the rebuild removes it
            do r = 1, src%nsink
                if (region_depth(src%sinks(r)%shape, src%sinks(r)%g, p%pos(:, i)) >= 0.0_dp) &
                    src%sink_due = .true.
            end do
            ! the first region that holds the centre drives it
            hit = 0
            sbest = 0.0_dp
            do r = 1, src%nd
                s = driven_depth(src%d(r), p%pos(:, i))
                if (s >= 0.0_dp) then
                    hit = r
                    sbest = s
                    exit
                end if
            end do
            if (hit > 0) then
                if (p%fixed(i) == 0_i1) then
                    ework = ework - free_energy(i)
                    p%fixed(i) = fixed_driven
                end if
                p%vel(:, i) = driven_field(src%d(hit), p%pos(:, i), sbest)
                if (rotation) p%omega(:, i) = 0.0_dp
            else if (p%fixed(i) == fixed_driven) then
                p%fixed(i) = 0_i1
                ework = ework + free_energy(i)
            end if
        end do
    contains
        !> The energy particle i counts for among the free particles now [J]: kinetic
        !! (with the whole-step velocity), rotational, potential in the body forces.
        function free_energy(j) result(e)
            integer, intent(in) :: j
            real(dp) :: e, v(3), w(3), a(3), rv(3), d2, h
            h = 0.5_dp * dt
            a = bf%g
            d2 = 0.0_dp
            if (bf%central) then
                rv = p%pos(:, j) - bf%center
                d2 = sum(rv**2)
                if (d2 > 0.0_dp) a = a - bf%mu * rv / (d2 * sqrt(d2))
            end if
            v = p%vel(:, j)
            if (half) v = v + (h / p%mass(j)) * p%force(:, j) + h * a
            e = 0.5_dp * p%mass(j) * sum(v**2) - p%mass(j) * dot_product(bf%g, p%pos(:, j))
            if (bf%central .and. d2 > 0.0_dp) e = e - bf%mu * p%mass(j) / sqrt(d2)
            if (rotation) then
                w = p%omega(:, j)
                if (half) w = w + (h / p%inertia(j)) * p%torque(:, j)
                e = e + 0.5_dp * p%inertia(j) * sum(w**2)
            end if
        end function free_energy
    end subroutine driven_update

    !> The particles whose position at the last rebuild (pos0) is within skin of a region,
    !! and every particle driven now, in index order.
    subroutine make_near(src, p, skin, err)
        type(sources_type), intent(inout) :: src
        type(particles_type), intent(in) :: p
        real(dp), intent(in) :: skin
        type(error_type), intent(inout) :: err
        integer :: i, r, m, stat
        logical :: near
        integer(i4), allocatable :: t(:)
        m = 0
        if (.not. allocated(src%near)) then
            allocate(src%near(max(64, p%n / 64)), stat=stat)
            if (stat /= 0) then
                call raise(err, err_memory, 'cannot allocate the list of particles near ' &
                    // 'the driven regions')
                return
            end if
        end if
        do i = 1, p%n
            near = p%fixed(i) == fixed_driven
            if (.not. near) then
                do r = 1, src%nd
                    if (driven_depth(src%d(r), p%pos0(:, i)) > -skin) then
                        near = .true.
                        exit
                    end if
                end do
            end if
            if (.not. near) then
                do r = 1, src%nsink
                    if (region_depth(src%sinks(r)%shape, src%sinks(r)%g, p%pos0(:, i)) &
                            > -skin) then
                        near = .true.
                        exit
                    end if
                end do
            end if
            if (.not. near) cycle
            if (m == size(src%near)) then
                ! grown geometrically: the old list copied once per doubling
                allocate(t(2 * m), stat=stat)
                if (stat /= 0) then
                    call raise(err, err_memory, 'cannot allocate the list of particles ' &
                        // 'near the driven regions')
                    return
                end if
                t(1:m) = src%near(1:m)
                call move_alloc(t, src%near)
            end if
            m = m + 1
            src%near(m) = i
        end do
        src%nnear = m
    end subroutine make_near

    !> Sizes of the checkpoint section: ni integers, nr reals.
    pure subroutine sources_sizes(src, ni, nr)
        type(sources_type), intent(in) :: src
        integer, intent(out) :: ni, nr
        integer :: k
        ni = 5 + 2 * src%nd + 2 * src%nsink + 6 * src%nsrc
        nr = 3 + n_rpack * src%nd + (n_geo + 2) * src%nsink + (n_geo + 15) * src%nsrc
        if (.not. any_sizes(src)) return
        ! the size distributions' block: [tag, (dist, nlist) per source]; [(dpar, lr(1:
        ! nlist), lp(1:nlist)) per source]
        ni = ni + 1 + 2 * src%nsrc
        do k = 1, src%nsrc
            nr = nr + 2 + 2 * src%srcs(k)%nlist
        end do
    end subroutine sources_sizes

    !> Whether a source has a size distribution other than uniform radii (then, and only
    !! then, the checkpoint section ends with their block: older files read unchanged).
    pure function any_sizes(src) result(yes)
        type(sources_type), intent(in) :: src
        logical :: yes
        integer :: k
        yes = .false.
        do k = 1, src%nsrc
            if (src%srcs(k)%dist /= size_uniform) yes = .true.
        end do
    end function any_sizes

    !> The checkpoint section: ints = [nd, nsink, nsrc, next id, sink due, (shape, field)
    !! per region, (shape, recycle_to) per sink, (shape, mode, material, tries, stream 1,
    !! stream 2) per source]; reals = [e_driven, e_exchange accounts, step of the last
    !! insertion attempt, (g, vel, speed, vc, edge) per region, (g, removed, removed
    !! mass) per sink, (g, rate, count, rmin, rmax, density, vel, start, stop, inserted,
    !! failed, inserted mass, recycled mass, next radius) per source]. The list of near
    !! particles is not kept (made anew after a restart: the same list, from the same
    !! pos0).
    subroutine sources_pack(src, edrive, eexch, ints, reals)
        type(sources_type), intent(in) :: src
        real(dp), intent(in) :: edrive, eexch
        integer(i4), intent(out) :: ints(:)
        real(dp), intent(out) :: reals(:)
        integer :: k, o, q
        ints(1:5) = [int(src%nd, i4), int(src%nsink, i4), int(src%nsrc, i4), src%next_id, &
            merge(1_i4, 0_i4, src%sink_due)]
        reals(1:2) = [edrive, eexch]
        reals(3) = real(src%last_attempt, dp)
        q = 5
        o = 3
        do k = 1, src%nd
            ints(q + 1:q + 2) = [src%d(k)%shape, src%d(k)%mode]
            q = q + 2
            reals(o + 1:o + n_geo) = src%d(k)%g
            reals(o + n_geo + 1:o + n_geo + 3) = src%d(k)%vel
            reals(o + n_geo + 4) = src%d(k)%speed
            reals(o + n_geo + 5:o + n_geo + 7) = src%d(k)%vc
            reals(o + n_geo + 8) = src%d(k)%edge
            o = o + n_rpack
        end do
        do k = 1, src%nsink
            associate (z => src%sinks(k))
                ints(q + 1:q + 2) = [z%shape, z%recycle_to]
                q = q + 2
                reals(o + 1:o + n_geo) = z%g
                reals(o + n_geo + 1:o + n_geo + 2) = [real(z%removed, dp), z%removed_mass]
                o = o + n_geo + 2
            end associate
        end do
        do k = 1, src%nsrc
            associate (z => src%srcs(k))
                ints(q + 1:q + 6) = [int(z%shape, i4), int(z%mode, i4), int(z%mat, i4), &
                    int(z%tries, i4), z%s1, z%s2]
                q = q + 6
                reals(o + 1:o + n_geo) = z%g
                reals(o + n_geo + 1:o + n_geo + 15) = [z%rate, z%count, z%rmin, z%rmax, &
                    z%density, z%vel, z%start, z%stop, real(z%inserted, dp), &
                    real(z%failed, dp), z%inserted_mass, z%recycled_mass, z%next_r]
                o = o + n_geo + 15
            end associate
        end do
        if (.not. any_sizes(src)) return
        ints(q + 1) = sizes_tag
        q = q + 1
        do k = 1, src%nsrc
            associate (z => src%srcs(k))
                ints(q + 1:q + 2) = [int(z%dist, i4), int(z%nlist, i4)]
                q = q + 2
                reals(o + 1:o + 2) = z%dpar
                reals(o + 3:o + 2 + z%nlist) = z%lr(1:z%nlist)
                reals(o + 3 + z%nlist:o + 2 + 2 * z%nlist) = z%lp(1:z%nlist)
                o = o + 2 + 2 * z%nlist
            end associate
        end do
    end subroutine sources_pack

    !> Inverse of sources_pack (stat /= 0: the section is inconsistent).
    subroutine sources_unpack(src, ints, reals, edrive, eexch, stat)
        type(sources_type), intent(inout) :: src
        integer(i4), intent(in) :: ints(:)
        real(dp), intent(in) :: reals(:)
        real(dp), intent(out) :: edrive, eexch
        integer, intent(out) :: stat
        integer :: k, o, q, nd, nk, ns, nib, nrb, nl
        stat = 1
        edrive = 0.0_dp
        eexch = 0.0_dp
        if (size(ints) < 5 .or. size(reals) < 3) return
        nd = ints(1)
        nk = ints(2)
        ns = ints(3)
        if (nd < 0 .or. nk < 0 .or. ns < 0) return
        nib = 5 + 2 * nd + 2 * nk + 6 * ns
        nrb = 3 + n_rpack * nd + (n_geo + 2) * nk + (n_geo + 15) * ns
        if (size(ints) < nib .or. size(reals) < nrb) return
        if (size(ints) > nib) then
            ! the size distributions' block
            if (size(ints) /= nib + 1 + 2 * ns .or. ints(nib + 1) /= sizes_tag) return
            nl = 0
            do k = 1, ns
                if (ints(nib + 2 * k + 1) < 0 .or. ints(nib + 2 * k + 1) > max_sizes) return
                nl = nl + ints(nib + 2 * k + 1)
            end do
            if (size(reals) /= nrb + 2 * ns + 2 * nl) return
        else if (size(reals) /= nrb) then
            return
        end if
        call sources_free(src)
        allocate(src%d(nd), src%sinks(nk), src%srcs(ns))
        src%next_id = ints(4)
        src%sink_due = ints(5) /= 0
        edrive = reals(1)
        eexch = reals(2)
        src%last_attempt = nint(reals(3), i8)
        q = 5
        o = 3
        do k = 1, nd
            src%d(k)%shape = ints(q + 1)
            src%d(k)%mode = ints(q + 2)
            q = q + 2
            src%d(k)%g = reals(o + 1:o + n_geo)
            src%d(k)%vel = reals(o + n_geo + 1:o + n_geo + 3)
            src%d(k)%speed = reals(o + n_geo + 4)
            src%d(k)%vc = reals(o + n_geo + 5:o + n_geo + 7)
            src%d(k)%edge = reals(o + n_geo + 8)
            o = o + n_rpack
        end do
        do k = 1, nk
            associate (z => src%sinks(k))
                z%shape = ints(q + 1)
                z%recycle_to = ints(q + 2)
                q = q + 2
                z%g = reals(o + 1:o + n_geo)
                z%removed = nint(reals(o + n_geo + 1), i8)
                z%removed_mass = reals(o + n_geo + 2)
                o = o + n_geo + 2
            end associate
        end do
        do k = 1, ns
            associate (z => src%srcs(k))
                z%shape = ints(q + 1); z%mode = ints(q + 2); z%mat = ints(q + 3)
                z%tries = ints(q + 4); z%s1 = ints(q + 5); z%s2 = ints(q + 6)
                q = q + 6
                z%g = reals(o + 1:o + n_geo)
                o = o + n_geo
                z%rate = reals(o + 1); z%count = reals(o + 2); z%rmin = reals(o + 3)
                z%rmax = reals(o + 4); z%density = reals(o + 5); z%vel = reals(o + 6:o + 8)
                z%start = reals(o + 9); z%stop = reals(o + 10)
                z%inserted = nint(reals(o + 11), i8); z%failed = nint(reals(o + 12), i8)
                z%inserted_mass = reals(o + 13); z%recycled_mass = reals(o + 14)
                z%next_r = reals(o + 15)
                o = o + 15
            end associate
        end do
        if (size(ints) > nib) then
            q = q + 1
            do k = 1, ns
                associate (z => src%srcs(k))
                    z%dist = ints(q + 1)
                    z%nlist = ints(q + 2)
                    q = q + 2
                    z%dpar = reals(o + 1:o + 2)
                    z%lr(1:z%nlist) = reals(o + 3:o + 2 + z%nlist)
                    z%lp(1:z%nlist) = reals(o + 3 + z%nlist:o + 2 + 2 * z%nlist)
                    o = o + 2 + 2 * z%nlist
                end associate
            end do
        end if
        src%nd = nd
        src%nsink = nk
        src%nsrc = ns
        stat = 0
    end subroutine sources_unpack
end module hidem_sources
