!> The driven regions of hidem_sources on a whole simulation: the calls the step, the
!! contract, the program and the checkpoint make (one call each in those shared files).
module hidem_sources_sim
    use hidem_kinds, only: dp, i1, i4, i8, pi
    use hidem_errors, only: error_type, raise, err_input, err_memory
    use hidem_sources, only: driven_add, driven_set_velocity, driven_update, n_geo, &
        sources_sizes, sources_pack, sources_unpack, sink_type, source_type, &
        check_geometry, rng_seed, rng_uniform, source_due, driven_depth, driven_type, &
        shape_box, shape_cylinder, shape_cap, shape_band, source_next_radius, &
        source_set_sizes
    use hidem_cards, only: card_type, card_ptr_type, pool_put, chain_release
    use hidem_particles, only: particles_reserve
    use hidem_walls, only: wall_gap
    use hidem_forces, only: buffer_elastic_energy
    use hidem_state, only: sim_type, e_driven, e_exchange
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    implicit none
    private

    public :: sim_drive, sim_add_driven, sim_set_driven_velocity, sim_driven_info
    public :: sim_sources_section, sim_sources_restore
    public :: sim_add_sink, sim_add_source, sim_exchange, sim_exchange_due
    public :: sim_exchange_report, sim_set_source_sizes

contains

    !> Update the driven particles and book the energy of those that entered or left a
    !! region (hidem_sources' driven_update; half: between the force phase and the second
    !! half kick, else at the start of a run). Nothing to do without regions.
    subroutine sim_drive(sim, half, err)
        type(sim_type), intent(inout) :: sim
        logical, intent(in) :: half
        type(error_type), intent(inout) :: err
        real(dp) :: ework
        call driven_update(sim%src, sim%p, sim%bf, sim%dt, sim%skin, sim%rotation, &
            sim%nrebuild, half, ework, err)
        if (err%code == 0) sim%acc(e_driven) = sim%acc(e_driven) + ework
    end subroutine sim_drive

    !> Add a driven region (hidem_sources' driven_add); k: its index (1-based).
    subroutine sim_add_driven(sim, shape, g, mode, vel, speed, vc, edge, k, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: shape, mode
        real(dp), intent(in) :: g(n_geo), vel(3), speed, vc(3), edge
        integer, intent(out) :: k
        type(error_type), intent(inout) :: err
        call driven_add(sim%src, shape, g, mode, vel, speed, vc, edge, k, err)
    end subroutine sim_add_driven

    !> A new field for driven region k, in effect from the start of the next run.
    subroutine sim_set_driven_velocity(sim, k, mode, vel, speed, vc, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: k, mode
        real(dp), intent(in) :: vel(3), speed, vc(3)
        type(error_type), intent(inout) :: err
        call driven_set_velocity(sim%src, k, mode, vel, speed, vc, err)
    end subroutine sim_set_driven_velocity

    !> Driven region k as stored: shape, geometry, field, edge; nd: the number of regions
    !! (k out of range: only nd is set).
    subroutine sim_driven_info(sim, k, nd, shape, g, mode, vel, speed, vc, edge)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: k
        integer, intent(out) :: nd, shape, mode
        real(dp), intent(out) :: g(n_geo), vel(3), speed, vc(3), edge
        nd = sim%src%nd
        shape = 0; mode = 0; g = 0; vel = 0; speed = 0; vc = 0; edge = 0
        if (k < 1 .or. k > nd) return
        shape = sim%src%d(k)%shape
        mode = sim%src%d(k)%mode
        g = sim%src%d(k)%g
        vel = sim%src%d(k)%vel
        speed = sim%src%d(k)%speed
        vc = sim%src%d(k)%vc
        edge = sim%src%d(k)%edge
    end subroutine sim_driven_info

    !> The checkpoint section of the regions (present when iset(13) bit 12 is set).
    subroutine sim_sources_section(sim, ints, reals)
        type(sim_type), intent(in) :: sim
        integer(i4), allocatable, intent(out) :: ints(:)
        real(dp), allocatable, intent(out) :: reals(:)
        integer :: ni, nr
        call sources_sizes(sim%src, ni, nr)
        allocate(ints(ni), reals(nr))
        call sources_pack(sim%src, sim%acc(e_driven), sim%acc(e_exchange), ints, reals)
    end subroutine sim_sources_section

    !> Load the section written by sim_sources_section (after the rest of a checkpoint).
    subroutine sim_sources_restore(sim, ints, reals, err)
        type(sim_type), intent(inout) :: sim
        integer(i4), intent(in) :: ints(:)
        real(dp), intent(in) :: reals(:)
        type(error_type), intent(inout) :: err
        integer :: stat
        real(dp) :: e, ex
        call sources_unpack(sim%src, ints, reals, e, ex, stat)
        if (stat /= 0) then
            call raise(err, err_input, 'the checkpoint''s driven regions, sinks and ' &
                // 'sources are inconsistent')
            return
        end if
        sim%acc(e_driven) = e
        sim%acc(e_exchange) = ex
    end subroutine sim_sources_restore

    ! ---- sinks and sources ---------------------------------------------------------

    !> Add a sink (shape and geometry as a driven region's); recycle_to: the source (1-
    !! based) that gets the mass it removes, 0 none. k: its index.
    subroutine sim_add_sink(sim, shape, g, recycle_to, k, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: shape, recycle_to
        real(dp), intent(in) :: g(n_geo)
        integer, intent(out) :: k
        type(error_type), intent(inout) :: err
        type(sink_type), allocatable :: t(:)
        character(len=160) :: m
        k = 0
        call check_geometry(shape, g, err)
        if (err%code /= 0) return
        if (recycle_to < 0 .or. recycle_to > sim%src%nsrc) then
            write(m, '(a,i0,a,i0,a)') 'sink: recycle_to = ', recycle_to, &
                ' names no source (there are ', sim%src%nsrc, ')'
            call raise(err, err_input, m)
            return
        end if
        allocate(t(sim%src%nsink + 1))
        if (sim%src%nsink > 0) t(1:sim%src%nsink) = sim%src%sinks
        t(sim%src%nsink + 1)%shape = shape
        t(sim%src%nsink + 1)%g = normalised(shape, g)
        t(sim%src%nsink + 1)%recycle_to = recycle_to
        call move_alloc(t, sim%src%sinks)
        sim%src%nsink = sim%src%nsink + 1
        k = sim%src%nsink
        sim%src%near_at = -1
    end subroutine sim_add_sink

    !> Add a source: region (shape, g), mode 1 rate amount [kg/s] or 2 count amount
    !! (particles over [start, stop] s, stop finite), radii uniform in [rmin, rmax] [m],
    !! velocity vel [m/s], material mat (1-based), stream seed (>= 0), tries per
    !! particle. k: its index.
    subroutine sim_add_source(sim, shape, g, mode, amount, rmin, rmax, vel, mat, seed, &
            start, stop, tries, k, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: shape, mode, mat, tries
        real(dp), intent(in) :: g(n_geo), amount, rmin, rmax, vel(3), start, stop
        integer(i8), intent(in) :: seed
        integer, intent(out) :: k
        type(error_type), intent(inout) :: err
        type(source_type), allocatable :: t(:)
        type(source_type) :: z
        character(len=200) :: m
        k = 0
        call check_geometry(shape, g, err)
        if (err%code /= 0) return
        m = ''
        if (mode /= 1 .and. mode /= 2) then
            m = 'the mode must be 1 (rate) or 2 (count)'
        else if (.not. (ieee_is_finite(amount) .and. amount > 0.0_dp)) then
            m = 'the rate or count must be finite and > 0'
        else if (.not. (ieee_is_finite(rmin) .and. rmin > 0.0_dp .and. ieee_is_finite(rmax) &
                .and. rmax >= rmin)) then
            m = 'the radii need 0 < rmin <= rmax, finite'
        else if (.not. all(ieee_is_finite(vel))) then
            m = 'the velocity must be finite'
        else if (mat < 1 .or. mat > sim%nmat) then
            m = 'the material does not exist'
        else if (seed < 0) then
            m = 'the seed must be >= 0'
        else if (tries < 1) then
            m = 'tries must be >= 1'
        else if (.not. (ieee_is_finite(start) .and. stop > start)) then
            m = 'the times need start finite and stop > start'
        else if (mode == 2 .and. .not. ieee_is_finite(stop)) then
            m = 'a count needs a finite stop'
        end if
        if (len_trim(m) > 0) then
            call raise(err, err_input, 'source: ' // trim(m))
            return
        end if
        z%shape = shape
        z%g = normalised(shape, g)
        z%mode = mode
        if (mode == 1) then
            z%rate = amount
        else
            z%count = amount
        end if
        z%rmin = rmin
        z%rmax = rmax
        z%vel = vel
        z%mat = mat
        z%density = sim%mats(mat)%density
        z%start = start
        z%stop = stop
        z%tries = tries
        call rng_seed(z, seed)
        z%next_r = rmin + (rmax - rmin) * rng_uniform(z)
        allocate(t(sim%src%nsrc + 1))
        if (sim%src%nsrc > 0) t(1:sim%src%nsrc) = sim%src%srcs
        t(sim%src%nsrc + 1) = z
        call move_alloc(t, sim%src%srcs)
        sim%src%nsrc = sim%src%nsrc + 1
        k = sim%src%nsrc
    end subroutine sim_add_source

    !> Give source k (1-based) a size distribution (hidem_sources source_set_sizes),
    !! before it inserted anything.
    subroutine sim_set_source_sizes(sim, k, dist, par, nl, radii, fractions, by_mass, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: k, dist, nl
        real(dp), intent(in) :: par(2), radii(:), fractions(:)
        logical, intent(in) :: by_mass
        type(error_type), intent(inout) :: err
        character(len=120) :: m
        if (k < 1 .or. k > sim%src%nsrc) then
            write(m, '(a,i0,a,i0,a)') 'source ', k, ' does not exist (there are ', &
                sim%src%nsrc, ')'
            call raise(err, err_input, m)
            return
        end if
        call source_set_sizes(sim%src%srcs(k), dist, par, nl, radii, fractions, by_mass, err)
    end subroutine sim_set_source_sizes

    !> The geometry as the core keeps it (axes made unit vectors), as driven_add does.
    function normalised(shape, g) result(h)
        integer, intent(in) :: shape
        real(dp), intent(in) :: g(n_geo)
        real(dp) :: h(n_geo)
        h = g
        if (shape /= shape_box) h(4:6) = g(4:6) / norm2(g(4:6))
        if (shape == shape_band .and. g(13) < pi) then
            h(10:12) = g(10:12) - dot_product(g(10:12), h(4:6)) * h(4:6)
            h(10:12) = h(10:12) / norm2(h(10:12))
        end if
    end function normalised

    !> Whether the next step must rebuild for the sinks and sources: a particle is in a
    !! sink, or a source owes a particle and its last attempt is sim%src%every steps ago.
    function sim_exchange_due(sim) result(yes)
        type(sim_type), intent(in) :: sim
        logical :: yes
        integer :: k
        yes = sim%src%sink_due
        if (yes .or. sim%step - sim%src%last_attempt < sim%src%every) return
        do k = 1, sim%src%nsrc
            if (source_due(sim%src%srcs(k), sim%time)) then
                yes = .true.
                return
            end if
        end do
    end function sim_exchange_due

    !> At the start of a candidate rebuild: remove the particles in sinks (their cards
    !! with them; the others keep their ids and order), then insert what the sources owe.
    !! The energy the removed particles take out and the inserted ones bring in is the
    !! ledger's e_exchange.
    subroutine sim_exchange(sim, err)
        type(sim_type), intent(inout) :: sim
        type(error_type), intent(inout) :: err
        if (sim%src%nsink > 0) call remove_in_sinks(sim, err)
        if (err%code /= 0) return
        if (sim%src%nsrc > 0 .and. sim%step - sim%src%last_attempt >= sim%src%every) then
            call insert_from_sources(sim, err)
            sim%src%last_attempt = sim%step
        end if
    end subroutine sim_exchange

    !> The energy particle i counts for in the ledger's free sums [J] (0 if prescribed or
    !! driven): kinetic, rotational, potential in the body forces.
    function particle_energy(sim, i) result(e)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: i
        real(dp) :: e, d2
        e = 0.0_dp
        if (sim%p%fixed(i) /= 0_i1) return
        e = 0.5_dp * sim%p%mass(i) * sum(sim%p%vel(:, i)**2) &
            - sim%p%mass(i) * dot_product(sim%bf%g, sim%p%pos(:, i))
        if (sim%rotation) e = e + 0.5_dp * sim%p%inertia(i) * sum(sim%p%omega(:, i)**2)
        if (sim%bf%central) then
            d2 = sum((sim%p%pos(:, i) - sim%bf%center)**2)
            if (d2 > 0.0_dp) e = e - sim%bf%mu * sim%p%mass(i) / sqrt(d2)
        end if
    end function particle_energy

    function elastic_now(sim) result(u)
        type(sim_type), intent(in) :: sim
        real(dp) :: u
        integer(i4) :: dummy(1)
        u = 0.0_dp
        if (.not. (sim%prepared .and. sim%ledger_set .and. sim%p%n > 0)) return
        u = buffer_elastic_energy(sim%model, sim%pairs, sim%nmat, sim%pool, sim%heads, &
            sim%walls, sim%p%n, .true., dummy, sim%p%pos, sim%p%radius, sim%p%mat)
    end function elastic_now

    !> Remove every particle (not prescribed by the user) whose centre is in a sink.
    subroutine remove_in_sinks(sim, err)
        type(sim_type), intent(inout) :: sim
        type(error_type), intent(inout) :: err
        integer :: i, k, n, m, stat, u
        integer(i4), allocatable :: newi(:), newu(:)
        logical, allocatable :: rm(:), rmu(:)
        real(dp) :: eout, el0
        type(card_type), pointer :: c, prev, nxt
        sim%src%sink_due = .false.
        n = sim%p%n
        allocate(rm(max(n, 1)), stat=stat)
        if (stat /= 0) then
            call raise(err, err_memory, 'cannot allocate the sinks'' work arrays')
            return
        end if
        m = 0
        do i = 1, n
            rm(i) = .false.
            if (sim%p%fixed(i) == 1_i1) cycle
            do k = 1, sim%src%nsink
                if (in_region(sim%src%sinks(k)%shape, sim%src%sinks(k)%g, sim%p%pos(:, i))) then
                    rm(i) = .true.
                    m = m + 1
                    sim%src%sinks(k)%removed = sim%src%sinks(k)%removed + 1
                    sim%src%sinks(k)%removed_mass = sim%src%sinks(k)%removed_mass &
                        + sim%p%mass(i)
                    if (sim%src%sinks(k)%recycle_to > 0) then
                        associate (z => sim%src%srcs(sim%src%sinks(k)%recycle_to))
                            z%recycled_mass = z%recycled_mass + sim%p%mass(i)
                        end associate
                    end if
                    exit
                end if
            end do
        end do
        if (m == 0) return
        allocate(newi(n), newu(n), rmu(n), stat=stat)
        if (stat /= 0) then
            call raise(err, err_memory, 'cannot allocate the sinks'' work arrays')
            return
        end if
        el0 = elastic_now(sim)
        eout = 0.0_dp
        k = 0
        do i = 1, n
            if (rm(i)) then
                eout = eout + particle_energy(sim, i)
                newi(i) = 0
            else
                k = k + 1
                newi(i) = k
            end if
        end do
        ! the user's order of the survivors: their order before, closed up
        do i = 1, n
            rmu(sim%p%uidx(i)) = rm(i)
        end do
        u = 0
        do i = 1, n
            if (.not. rmu(i)) u = u + 1
            newu(i) = u
        end do
        ! cards: the removed particles' chains go back to the pool, and the cards of the
        ! others that name a removed partner; the others' partners renumbered (the order
        ! of the survivors is kept, so the chains stay sorted and a pair stays with its
        ! lower index)
        do i = 1, n
            if (rm(i)) then
                call chain_release(sim%pool, sim%heads(i))
                cycle
            end if
            prev => null()
            c => sim%heads(i)%p
            do while (associated(c))
                nxt => c%next
                if (c%j > 0) then
                    if (rm(c%j)) then
                        if (associated(prev)) then
                            prev%next => nxt
                        else
                            sim%heads(i)%p => nxt
                        end if
                        call pool_put(sim%pool, c)
                        sim%cards_removed = sim%cards_removed + 1
                        c => nxt
                        cycle
                    end if
                    c%j = newi(c%j)
                    c%jl = c%j
                end if
                prev => c
                c => nxt
            end do
        end do
        ! the particles closed up in place, in their order
        do i = 1, n
            k = newi(i)
            if (k == 0 .or. k == i) cycle
            sim%p%pos(:, k) = sim%p%pos(:, i)
            sim%p%vel(:, k) = sim%p%vel(:, i)
            sim%p%omega(:, k) = sim%p%omega(:, i)
            sim%p%force(:, k) = sim%p%force(:, i)
            sim%p%torque(:, k) = sim%p%torque(:, i)
            sim%p%pos0(:, k) = sim%p%pos0(:, i)
            sim%p%radius(k) = sim%p%radius(i)
            sim%p%mass(k) = sim%p%mass(i)
            sim%p%inertia(k) = sim%p%inertia(i)
            sim%p%mat(k) = sim%p%mat(i)
            sim%p%id(k) = sim%p%id(i)
            sim%p%fixed(k) = sim%p%fixed(i)
            sim%p%uidx(k) = sim%p%uidx(i)
            sim%heads(k)%p => sim%heads(i)%p
        end do
        do i = 1, n - m
            sim%p%uidx(i) = newu(sim%p%uidx(i))
        end do
        do i = n - m + 1, n
            sim%heads(i)%p => null()
        end do
        sim%p%n = n - m
        sim%pool%owners = .false.
        sim%div%segs = .false.
        sim%src%near_at = -1
        if (sim%ledger_set) sim%acc(e_exchange) = sim%acc(e_exchange) - eout &
            - (el0 - elastic_now(sim))
    end subroutine remove_in_sinks

    !> Whether x is in the region (shape, g).
    function in_region(shape, g, x) result(yes)
        integer, intent(in) :: shape
        real(dp), intent(in) :: g(n_geo), x(3)
        logical :: yes
        type(driven_type) :: d
        d%shape = shape
        d%g = g
        yes = driven_depth(d, x) >= 0.0_dp
    end function in_region

    !> A point of the region (shape, g) drawn from source z's stream: uniform in a box
    !! or a cylinder; in a cap or band, radius^3 uniform over the shell and a direction
    !! uniform over the cap or the band's arc (then tested against the region).
    function draw_point(z) result(x)
        type(source_type), intent(inout) :: z
        real(dp) :: x(3), a(3), b(3), c(3), rr, ct, st, ph, rin, rout, half, t
        select case (z%shape)
        case (shape_box)
            x = z%g(1:3) + (z%g(4:6) - z%g(1:3)) * [rng_uniform(z), rng_uniform(z), &
                rng_uniform(z)]
        case (shape_cylinder)
            call frame(z%g(4:6), a, b)
            rr = z%g(7) * sqrt(rng_uniform(z))
            ph = 2.0_dp * pi * rng_uniform(z)
            t = z%g(8) * (2.0_dp * rng_uniform(z) - 1.0_dp)
            x = z%g(1:3) + t * z%g(4:6) + rr * (cos(ph) * a + sin(ph) * b)
        case default
            rout = z%g(8)
            rin = z%g(8) - z%g(9)
            rr = (rin**3 + (rout**3 - rin**3) * rng_uniform(z))**(1.0_dp / 3.0_dp)
            if (z%shape == shape_cap) then
                call frame(z%g(4:6), a, b)
                ct = 1.0_dp - (1.0_dp - cos(z%g(7))) * rng_uniform(z)
                st = sqrt(max(0.0_dp, 1.0_dp - ct * ct))
                ph = 2.0_dp * pi * rng_uniform(z)
                x = z%g(1:3) + rr * (ct * z%g(4:6) + st * (cos(ph) * a + sin(ph) * b))
            else
                ! band: the height above the plane uniform in its width, the angle along
                ! the circle uniform over the arc
                half = min(0.5_dp * z%g(7), rr)
                t = half * (2.0_dp * rng_uniform(z) - 1.0_dp)
                if (z%g(13) < pi) then
                    a = z%g(10:12)
                else
                    call frame(z%g(4:6), a, c)
                end if
                b = cross(z%g(4:6), a)
                ph = min(z%g(13), pi) * (2.0_dp * rng_uniform(z) - 1.0_dp)
                st = sqrt(max(0.0_dp, rr * rr - t * t))
                x = z%g(1:3) + t * z%g(4:6) + st * (cos(ph) * a + sin(ph) * b)
            end if
        end select
    contains
        pure function cross(u, v) result(w)
            real(dp), intent(in) :: u(3), v(3)
            real(dp) :: w(3)
            w = [u(2) * v(3) - u(3) * v(2), u(3) * v(1) - u(1) * v(3), &
                u(1) * v(2) - u(2) * v(1)]
        end function cross
        pure subroutine frame(n, e1, e2)
            real(dp), intent(in) :: n(3)
            real(dp), intent(out) :: e1(3), e2(3)
            if (abs(n(1)) < 0.9_dp) then
                e1 = cross(n, [1.0_dp, 0.0_dp, 0.0_dp])
            else
                e1 = cross(n, [0.0_dp, 1.0_dp, 0.0_dp])
            end if
            e1 = e1 / norm2(e1)
            e2 = cross(n, e1)
        end subroutine frame
    end function draw_point

    !> Insert what the sources owe now (each particle at up to tries places drawn from
    !! the source's stream; a place is taken only when the sphere overlaps no particle
    !! and no wall: the source then waits for room, its shortfall carried).
    subroutine insert_from_sources(sim, err)
        type(sim_type), intent(inout) :: sim
        type(error_type), intent(inout) :: err
        integer :: k, i, j, t, nl, stat, w, n
        integer(i4), allocatable :: near(:), tmp(:)
        real(dp) :: x(3), r, rmaxp, mass, reach
        logical :: ok
        type(driven_type) :: d
        type(card_ptr_type), allocatable :: heads(:)
        rmaxp = 0.0_dp
        if (sim%p%n > 0) rmaxp = maxval(sim%p%radius(1:sim%p%n))
        do k = 1, sim%src%nsrc
            associate (z => sim%src%srcs(k))
                if (.not. source_due(z, sim%time)) cycle
                ! the particles that may touch a sphere of this source: centre within
                ! rmax + rmaxp of its region (driven_depth bounds the distance)
                d%shape = z%shape
                d%g = z%g
                reach = z%rmax + max(rmaxp, z%rmax)
                allocate(near(64))
                nl = 0
                do i = 1, sim%p%n
                    if (driven_depth(d, sim%p%pos(:, i)) > -reach) call push(i)
                end do
                do while (source_due(z, sim%time))
                    r = z%next_r
                    ok = .false.
                    do t = 1, z%tries
                        x = draw_point(z)
                        if (driven_depth(d, x) < 0.0_dp) cycle
                        ok = .true.
                        do w = 1, sim%nwall
                            if (wall_gap(sim%walls(w), x, r) <= 0.0_dp) then
                                ok = .false.
                                exit
                            end if
                        end do
                        if (.not. ok) cycle
                        do j = 1, nl
                            i = near(j)
                            if (sum((sim%p%pos(:, i) - x)**2) <= (r + sim%p%radius(i))**2) then
                                ok = .false.
                                exit
                            end if
                        end do
                        if (ok) exit
                    end do
                    if (.not. ok) then
                        z%failed = z%failed + 1
                        exit
                    end if
                    ! append the particle (arrays and chain heads grown geometrically)
                    n = sim%p%n
                    if (n + 1 > sim%p%cap) then
                        call particles_reserve(sim%p, max(2 * sim%p%cap, n + 64), stat)
                        if (stat /= 0) then
                            call raise(err, err_memory, 'cannot grow the particle arrays ' &
                                // 'for a source')
                            return
                        end if
                    end if
                    if (n + 1 > size(sim%heads)) then
                        allocate(heads(max(2 * size(sim%heads), n + 64)), stat=stat)
                        if (stat /= 0) then
                            call raise(err, err_memory, 'cannot grow the chain heads for ' &
                                // 'a source')
                            return
                        end if
                        do i = 1, n
                            heads(i)%p => sim%heads(i)%p
                        end do
                        call move_alloc(heads, sim%heads)
                    end if
                    if (sim%src%next_id == 0) then
                        sim%src%next_id = 1
                        if (n > 0) sim%src%next_id = maxval(sim%p%id(1:n)) + 1
                    end if
                    n = n + 1
                    sim%p%n = n
                    sim%p%pos(:, n) = x
                    sim%p%pos0(:, n) = x
                    sim%p%vel(:, n) = z%vel
                    sim%p%omega(:, n) = 0.0_dp
                    sim%p%force(:, n) = 0.0_dp
                    sim%p%torque(:, n) = 0.0_dp
                    sim%p%radius(n) = r
                    mass = (4.0_dp / 3.0_dp) * pi * r**3 * z%density
                    sim%p%mass(n) = mass
                    sim%p%inertia(n) = 0.4_dp * mass * r * r
                    sim%p%mat(n) = z%mat
                    sim%p%id(n) = sim%src%next_id
                    sim%src%next_id = sim%src%next_id + 1
                    sim%p%fixed(n) = 0_i1
                    sim%p%uidx(n) = n
                    sim%heads(n)%p => null()
                    call push(n)
                    z%inserted = z%inserted + 1
                    z%inserted_mass = z%inserted_mass + mass
                    if (sim%ledger_set) sim%acc(e_exchange) = sim%acc(e_exchange) &
                        + particle_energy(sim, n)
                    z%next_r = source_next_radius(z)
                end do
                deallocate(near)
            end associate
        end do
        sim%src%near_at = -1
        sim%pool%owners = .false.
        sim%div%segs = .false.
    contains
        subroutine push(ii)
            integer, intent(in) :: ii
            if (nl == size(near)) then
                allocate(tmp(2 * nl))
                tmp(1:nl) = near(1:nl)
                call move_alloc(tmp, near)
            end if
            nl = nl + 1
            near(nl) = ii
        end subroutine push
    end subroutine insert_from_sources

    !> What sink or source k has done: kind 1 sink: vals = [removed, removed mass [kg]];
    !! kind 2 source: [inserted, inserted mass [kg], target now (kg or count), failed
    !! attempts, recycled mass [kg]]. nk: how many of that kind exist.
    subroutine sim_exchange_report(sim, kind, k, nk, vals)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: kind, k
        integer, intent(out) :: nk
        real(dp), intent(out) :: vals(5)
        vals = 0.0_dp
        if (kind == 1) then
            nk = sim%src%nsink
            if (k < 1 .or. k > nk) return
            vals(1:2) = [real(sim%src%sinks(k)%removed, dp), sim%src%sinks(k)%removed_mass]
        else
            nk = sim%src%nsrc
            if (k < 1 .or. k > nk) return
            associate (z => sim%src%srcs(k))
                vals = [real(z%inserted, dp), z%inserted_mass, source_target_now(z), &
                    real(z%failed, dp), z%recycled_mass]
            end associate
        end if
    contains
        function source_target_now(z) result(x)
            use hidem_sources, only: source_target
            type(source_type), intent(in) :: z
            real(dp) :: x
            x = source_target(z, sim%time)
        end function source_target_now
    end subroutine sim_exchange_report
end module hidem_sources_sim
