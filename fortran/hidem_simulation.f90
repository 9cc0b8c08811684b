!> One simulation, set up and changed between runs: materials, law, particles (set,
!! appended, assigned), walls, regions. The one module the contract and the program use:
!! it passes on the state (hidem_state), the step (hidem_step), the critical step
!! (hidem_critical_step) and the reports (hidem_diagnostics).
module hidem_simulation
    use hidem_kinds, only: dp, i4, i8, i1
    use hidem_errors, only: error_type, raise, err_input, err_memory, err_state
    use hidem_materials, only: law_linear, law_hertz
    use hidem_particles, only: particles_type, particles_allocate, particles_reserve, particles_move
    use hidem_cards, only: card_ptr_type
    use hidem_walls, only: wall_type, wall_plane, wall_polygon, wall_cylinder, wall_sphere, &
        wall_set_polygon, wall_polygon_ok
    use hidem_division, only: division_plan, division_free, max_halo
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    !$ use omp_lib, only: omp_get_num_procs
    use hidem_state, only: sim_type, sim_reset, hidem_malloc_policy, n_iset, n_rset, &
        update_masses, release_cards, invalidate_cards, sim_settings_pack, &
        sim_settings_unpack, n_energies, e_kinetic, e_rotational, e_elastic, e_potential, &
        e_damping, e_friction, e_boundary, e_external, e_reference, e_closure
    use hidem_critical_step, only: sim_critical_dt
    use hidem_diagnostics, only: sim_energy_now, sim_energies, sim_memory, sim_card_count, &
        sim_cards, sim_contacts, sim_check_overlaps, sim_memory_estimate
    use hidem_step, only: sim_prepare, sim_rebuild, sim_forces, sim_advance, sim_yield
    use hidem_periodic, only: periodic_set, periodic_set_shear, periodic_view
    implicit none
    private

    public :: sim_set_settings, sim_set_body_forces, sim_set_energy_guard, sim_set_kernel
    public :: sim_set_sort, sim_set_rotation, sim_set_threads
    public :: sim_type, sim_reset, sim_set_materials, sim_set_law, sim_set_particles
    public :: hidem_malloc_policy, sim_begin_particles, sim_put_particles
    public :: sim_end_particles, sim_add_wall, sim_set_wall_motion, sim_prepare
    public :: sim_advance, sim_yield, sim_energies, sim_critical_dt, sim_rebuild, sim_forces
    public :: sim_set_regions, sim_memory, sim_energy_now, n_energies, sim_card_count
    public :: sim_cards, sim_contacts, sim_append_particles, sim_set_vectors
    public :: sim_check_overlaps, sim_memory_estimate, sim_settings_pack
    public :: sim_settings_unpack, n_iset, n_rset, e_kinetic, e_rotational, e_elastic
    public :: e_potential, e_damping, e_friction, e_boundary, e_external, e_reference
    public :: e_closure
    public :: sim_set_periodic, sim_set_shear, sim_get_images, sim_periodic_view

contains

    !> Materials from props(8, nmat): E [Pa], nu, rho [kg/m^3], e, mu, mu_r, kn [N/m],
    !! kt/kn. Refused (nothing changed) when a value is out of range.
    subroutine sim_set_materials(sim, nmat, props, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: nmat
        real(dp), intent(in) :: props(8, nmat)
        type(error_type), intent(inout) :: err
        integer :: k, nh
        character(len=400) :: m
        if (nmat < 1) then
            call raise(err, err_input, 'at least one material is needed')
            return
        end if
        do k = 1, nmat
            if (.not. all(ieee_is_finite(props(:, k)))) then
                write(m, '(a,i0,a)') 'material ', k, ' has a non-finite property'
                call raise(err, err_input, m)
                return
            end if
            if (props(1, k) <= 0.0_dp) call bad(k, 'young', props(1, k), 'must be > 0')
            if (props(2, k) <= -1.0_dp .or. props(2, k) >= 0.5_dp) &
                call bad(k, 'poisson', props(2, k), 'must be in (-1, 0.5)')
            if (props(3, k) <= 0.0_dp) call bad(k, 'density', props(3, k), 'must be > 0')
            if (props(4, k) <= 0.0_dp .or. props(4, k) > 1.0_dp) &
                call bad(k, 'restitution', props(4, k), 'must be in (0, 1]')
            if (props(5, k) < 0.0_dp) call bad(k, 'friction', props(5, k), 'must be >= 0')
            if (props(6, k) < 0.0_dp) call bad(k, 'rolling_friction', props(6, k), 'must be >= 0')
            if (props(7, k) <= 0.0_dp) call bad(k, 'kn', props(7, k), 'must be > 0')
            if (props(8, k) < 0.0_dp) call bad(k, 'kt_ratio', props(8, k), 'must be >= 0')
            if (err%code /= 0) return
        end do
        if (sim%p%n > 0) then
            if (maxval(sim%p%mat(1:sim%p%n)) > nmat) then
                call raise(err, err_input, 'particles use a material index beyond the new materials')
                return
            end if
        end if
        ! the cards' history layout follows the materials (a pair has friction when both
        ! partners have it); once the run has started it cannot change
        nh = merge(3, 0, any(props(5, :) > 0.0_dp)) + merge(3, 0, any(props(6, :) > 0.0_dp))
        if (sim%ledger_set .and. allocated(sim%pool%blocks) .and. nh /= sim%pool%nhist) then
            write(m, '(a,i0,a,i0,a)') 'these materials need ', nh, &
                ' history values per contact card, the running scene keeps ', &
                sim%pool%nhist, ': friction or rolling friction cannot be switched on or ' &
                // 'off for the whole scene once the run has started (give a material ' &
                // 'with friction before the first run, or start a new simulation)'
            call raise(err, err_state, m)
            return
        end if
        if (allocated(sim%mats)) deallocate(sim%mats)
        allocate(sim%mats(nmat))
        sim%nmat = nmat
        do k = 1, nmat
            sim%mats(k)%young = props(1, k)
            sim%mats(k)%poisson = props(2, k)
            sim%mats(k)%density = props(3, k)
            sim%mats(k)%restitution = props(4, k)
            sim%mats(k)%friction = props(5, k)
            sim%mats(k)%rolling_friction = props(6, k)
            sim%mats(k)%kn = props(7, k)
            sim%mats(k)%kt_ratio = props(8, k)
        end do
        if (sim%p%n > 0) call update_masses(sim)
        sim%prepared = .false.
    contains
        subroutine bad(kk, name, val, rule)
            integer, intent(in) :: kk
            character(len=*), intent(in) :: name, rule
            real(dp), intent(in) :: val
            character(len=200) :: mm
            write(mm, '(a,i0,a,a,a,es12.5,a,a)') 'material ', kk, ': ', name, ' = ', val, ' ', rule
            call raise(err, err_input, mm)
        end subroutine bad
    end subroutine sim_set_materials

    !> Contact law: law_linear (1) or law_hertz (2).
    subroutine sim_set_law(sim, law, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: law
        type(error_type), intent(inout) :: err
        character(len=100) :: m
        if (law /= law_linear .and. law /= law_hertz) then
            write(m, '(a,i0,a)') 'contact law ', law, ' is unknown: 1 = linear, 2 = hertz'
            call raise(err, err_input, m)
            return
        end if
        if (law /= sim%model%law .and. sim%cards_valid .and. sim%pool%nused > 0 &
            .and. sim%step > 0) then
            call raise(err, err_state, 'the contact law cannot change once the run has ' &
                // 'contact history; start a new simulation')
            return
        end if
        sim%model%law = law
        sim%prepared = .false.
    end subroutine sim_set_law

    !> Replace all particles. Arrays are (3, n) / (n); mat is 1-based; fixed = 1 marks a
    !! particle whose velocity and angular velocity are prescribed. Everything is checked
    !! before anything changes (a refused call leaves the simulation as it was).
    subroutine sim_set_particles(sim, n, pos, vel, omega, radius, mat, fixed, id, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: n
        real(dp), intent(in) :: pos(3, n), vel(3, n), omega(3, n), radius(n)
        integer(i4), intent(in) :: mat(n), fixed(n), id(n)
        type(error_type), intent(inout) :: err
        call check_particle_count(sim, n, err)
        if (err%code /= 0) return
        call check_particles(sim, 0, n, pos, vel, omega, radius, mat, err)
        if (err%code /= 0) return
        call sim_begin_particles(sim, n, halo_capacity(sim, n, pos, radius), err)
        if (err%code /= 0) return
        call sim_put_particles(sim, 1, n, pos, vel, omega, radius, mat, fixed, id, err)
        call sim_end_particles(sim)
    end subroutine sim_set_particles

    !> The particles in pieces (the program reads its particle file so, never holding a
    !! second copy of it): sim_begin_particles makes room for n particles in cap >= n
    !! slots (the extra ones for a division's halo), sim_put_particles fills particles
    !! i0 .. i0 + m - 1 (checked as sim_set_particles does), sim_end_particles finishes.
    !! A refused piece leaves the particles incomplete: the caller stops.
    subroutine sim_begin_particles(sim, n, cap, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: n, cap
        type(error_type), intent(inout) :: err
        type(particles_type) :: fresh
        type(card_ptr_type), allocatable :: heads(:)
        integer :: stat
        call check_particle_count(sim, n, err)
        if (err%code /= 0) return
        ! the new arrays beside the old: a refusal for memory leaves the simulation as it was
        call particles_allocate(fresh, n, stat, cap)
        if (stat == 0) allocate(heads(max(n, 1)), stat=stat)
        if (stat /= 0) then
            call raise(err, err_memory, 'cannot allocate the particle arrays')
            return
        end if
        call release_cards(sim)
        call particles_move(fresh, sim%p)
        call move_alloc(heads, sim%heads)
        call invalidate_cards(sim)
        sim%ledger_set = .false.
        sim%prepared = .false.
    end subroutine sim_begin_particles

    !> Fill particles i0 .. i0 + m - 1 (1-based) from (3, m) / (m) arrays.
    subroutine sim_put_particles(sim, i0, m, pos, vel, omega, radius, mat, fixed, id, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: i0, m
        real(dp), intent(in) :: pos(3, m), vel(3, m), omega(3, m), radius(m)
        integer(i4), intent(in) :: mat(m), fixed(m), id(m)
        type(error_type), intent(inout) :: err
        integer :: ie
        if (i0 < 1 .or. m < 0 .or. i0 + m - 1 > sim%p%n) then
            call raise(err, err_input, 'particles beyond the count given to sim_begin_particles')
            return
        end if
        call check_particles(sim, i0 - 1, m, pos, vel, omega, radius, mat, err)
        if (err%code /= 0) return
        ie = i0 + m - 1
        sim%p%pos(:, i0:ie) = pos
        sim%p%vel(:, i0:ie) = vel
        sim%p%omega(:, i0:ie) = omega
        sim%p%radius(i0:ie) = radius
        sim%p%mat(i0:ie) = mat
        sim%p%fixed(i0:ie) = int(fixed, i1)
        sim%p%id(i0:ie) = id
        sim%p%pos0(:, i0:ie) = pos
    end subroutine sim_put_particles

    !> After the last piece: masses and moments of inertia from the radii and materials.
    subroutine sim_end_particles(sim)
        type(sim_type), intent(inout) :: sim
        call update_masses(sim)
    end subroutine sim_end_particles

    !> A particle count the simulation can take: n >= 0, with the materials set.
    subroutine check_particle_count(sim, n, err)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: n
        type(error_type), intent(inout) :: err
        if (n < 0) then
            call raise(err, err_input, 'the particle count must be >= 0')
        else if (sim%nmat < 1) then
            call raise(err, err_state, 'set the materials before the particles')
        end if
    end subroutine check_particle_count

    !> Check m particles (numbered from offset + 1 in the messages, 0-based there):
    !! finite positive radii, finite state, existing materials.
    subroutine check_particles(sim, offset, m, pos, vel, omega, radius, mat, err)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: offset, m
        real(dp), intent(in) :: pos(3, m), vel(3, m), omega(3, m), radius(m)
        integer(i4), intent(in) :: mat(m)
        type(error_type), intent(inout) :: err
        integer :: i
        character(len=200) :: msg
        do i = 1, m
            if (.not. (ieee_is_finite(radius(i)) .and. radius(i) > 0.0_dp)) then
                write(msg, '(a,i0,a,es12.5,a)') 'particle ', offset + i - 1, ': radius = ', &
                    radius(i), ' must be finite and > 0'
                call raise(err, err_input, msg)
                return
            end if
            if (.not. (all(ieee_is_finite(pos(:, i))) .and. all(ieee_is_finite(vel(:, i))) &
                .and. all(ieee_is_finite(omega(:, i))))) then
                write(msg, '(a,i0,a)') 'particle ', offset + i - 1, &
                    ': position, velocity and angular velocity must be finite'
                call raise(err, err_input, msg)
                return
            end if
            if (mat(i) < 1 .or. mat(i) > sim%nmat) then
                write(msg, '(a,i0,a,i0,a,i0,a)') 'particle ', offset + i - 1, ': material ', &
                    mat(i) - 1, ' does not exist (there are ', sim%nmat, ')'
                call raise(err, err_input, msg)
                return
            end if
        end do
    end subroutine check_particles

    !> Slots to allocate for n particles at pos [m] with radii radius [m]: n, and with
    !! internal division also the halo slots of the threads (each the largest region's
    !! halo, with a quarter more for the halos to grow as the particles move). Made at
    !! once with the particles, the halo slots do not have to be added later by growing
    !! every array (which would hold old and new copies of one (3, n) array at once: a
    !! transient of 24 bytes per particle, the largest of a divided run).
    function halo_capacity(sim, n, pos, radius) result(cap)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: n
        real(dp), intent(in) :: pos(3, n), radius(n)
        integer :: cap, nth, mh, stat
        cap = n
        if (sim%div%nreg <= 1 .or. n < 2) return
        call division_plan(sim%div, n, pos, 2.0_dp * maxval(radius) + sim%skin, stat)
        if (stat /= 0) return
        mh = max_halo(sim%div)
        nth = max(1, min(sim%threads, sim%div%nreg))
        !$ nth = min(nth, omp_get_num_procs())
        cap = n + nth * (mh + mh / 4)
        call division_free(sim%div)
    end function halo_capacity

    !> Append m particles (arrays as for sim_set_particles) to those there are: every
    !! card keeps its history and the energy ledger goes on, the energy the new particles
    !! bring (kinetic, potential, elastic) booked as external input. Refused with nothing
    !! changed when a value is out of range, for memory, or when a new particle overlaps
    !! another or a wall by more than limit (of the smaller radius): worst returns that
    !! overlap and (wi, wj) the pair (1-based indices in the user's arrays, the new ones
    !! after the old; a wall as -w), for the caller's message.
    subroutine sim_append_particles(sim, m, pos, vel, omega, radius, mat, fixed, id, limit, &
            worst, wi, wj, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: m
        real(dp), intent(in) :: pos(3, m), vel(3, m), omega(3, m), radius(m), limit
        integer(i4), intent(in) :: mat(m), fixed(m), id(m)
        real(dp), intent(out) :: worst
        integer, intent(out) :: wi, wj
        type(error_type), intent(inout) :: err
        type(card_ptr_type), allocatable :: heads(:)
        integer(i4), allocatable :: mask(:)
        integer :: n0, n1, i, stat
        real(dp) :: e0
        character(len=200) :: msg
        worst = 0.0_dp
        wi = 0
        wj = 0
        n0 = sim%p%n
        if (n0 == 0) then
            call sim_set_particles(sim, m, pos, vel, omega, radius, mat, fixed, id, err)
            return
        end if
        if (m < 0 .or. int(n0, i8) + m > huge(1_i4) / 4) then
            call raise(err, err_input, 'the particle count would exceed the limit of ' &
                // 'the 32-bit particle indices (2^29)')
            return
        end if
        call check_particles(sim, n0, m, pos, vel, omega, radius, mat, err)
        if (err%code /= 0 .or. m == 0) return
        n1 = n0 + m
        ! room first: a failure here leaves the n0 particles and their cards as they were
        allocate(heads(n1), mask(n1), stat=stat)
        if (stat == 0) call particles_reserve(sim%p, max(sim%p%cap, n1), stat)
        if (stat /= 0) then
            call raise(err, err_memory, 'cannot allocate room for the new particles')
            return
        end if
        sim%p%pos(:, n0 + 1:n1) = pos
        sim%p%radius(n0 + 1:n1) = radius
        mask(1:n0) = 0
        mask(n0 + 1:n1) = 1
        call sim_check_overlaps(sim, n1, sim%p%pos, sim%p%radius, mask, worst, wi, wj, err)
        if (err%code == 0 .and. worst > limit) then
            wi = user_index(wi)
            if (wj > 0) wj = user_index(wj)
            write(msg, '(a,es10.3,a,es10.3,a)') 'a new particle overlaps by ', worst, &
                ' of the smaller radius (allowed ', limit, ')'
            call raise(err, err_input, msg)
        end if
        if (err%code /= 0) return      ! the slots beyond n0 are scratch: nothing changed
        e0 = 0.0_dp
        if (sim%ledger_set) e0 = sim_energy_now(sim)
        do i = 1, n0
            heads(i)%p => sim%heads(i)%p
        end do
        call move_alloc(heads, sim%heads)
        sim%p%vel(:, n0 + 1:n1) = vel
        sim%p%omega(:, n0 + 1:n1) = omega
        sim%p%force(:, n0 + 1:n1) = 0.0_dp
        sim%p%torque(:, n0 + 1:n1) = 0.0_dp
        sim%p%pos0(:, n0 + 1:n1) = pos
        sim%p%mat(n0 + 1:n1) = mat
        sim%p%fixed(n0 + 1:n1) = int(fixed, i1)
        sim%p%id(n0 + 1:n1) = id
        do i = n0 + 1, n1
            sim%p%uidx(i) = i
        end do
        sim%p%n = n1
        call update_masses(sim)
        call invalidate_cards(sim)
        call refresh_cards(sim, err)
        if (err%code == 0 .and. sim%ledger_set) &
            sim%acc(e_external) = sim%acc(e_external) + sim_energy_now(sim) - e0
    contains
        integer function user_index(k)
            integer, intent(in) :: k
            if (k <= n0) then
                user_index = sim%p%uidx(k)
            else
                user_index = k
            end if
        end function user_index
    end subroutine sim_append_particles

    !> Overwrite field 1 positions [m], 2 velocities [m/s] or 3 angular velocities
    !! [rad/s] of all particles from values(3, n) in the user's order. The change of
    !! mechanical energy (elastic energy included: the candidates are rebuilt at once for
    !! new positions, without a spatial sort, so that an unchanged state sums to the same
    !! bits) is booked as external input; assigning the present values changes nothing.
    subroutine sim_set_vectors(sim, field, n, values, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: field, n
        real(dp), intent(in) :: values(3, n)
        type(error_type), intent(inout) :: err
        real(dp) :: e0
        if (n /= sim%p%n) then
            call raise(err, err_input, 'the array must have one row per particle')
            return
        else if (.not. all(ieee_is_finite(values))) then
            call raise(err, err_input, 'values must be finite')
            return
        else if (field < 1 .or. field > 3) then
            call raise(err, err_input, 'unknown field')
            return
        end if
        e0 = 0.0_dp
        if (sim%ledger_set) e0 = sim_energy_now(sim)
        select case (field)
        case (1)
            sim%p%pos(:, 1:n) = values(:, sim%p%uidx(1:n))
            call invalidate_cards(sim)
            call refresh_cards(sim, err)
        case (2)
            sim%p%vel(:, 1:n) = values(:, sim%p%uidx(1:n))
        case (3)
            sim%p%omega(:, 1:n) = values(:, sim%p%uidx(1:n))
        end select
        sim%forces_valid = .false.
        if (err%code == 0 .and. sim%ledger_set) &
            sim%acc(e_external) = sim%acc(e_external) + sim_energy_now(sim) - e0
    end subroutine sim_set_vectors

    !> Once a run has started, candidates are rebuilt at once after a change (without a
    !! spatial sort), so that the ledger sees the elastic energy of the new state.
    subroutine refresh_cards(sim, err)
        type(sim_type), intent(inout) :: sim
        type(error_type), intent(inout) :: err
        if (sim%prepared .and. sim%ledger_set .and. .not. sim%cards_valid) &
            call sim_rebuild(sim, err, sort=.false.)
    end subroutine refresh_cards

    !> Add a wall; iw returns its 1-based index.
    !! kind 1 plane (point, normal), 2 polygon (verts(3, nv), counter-clockwise seen from
    !! the side the normal points to), 3 cylinder (point on axis, axis direction, radius,
    !! half_length (0 = infinite), inside /= 0: particles inside), 4 sphere (centre,
    !! radius, inside). mat 0 = rigid.
    subroutine sim_add_wall(sim, kind, point, normal, radius, half_length, inside, nv, verts, &
            mat, iw, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: kind, nv, inside, mat
        real(dp), intent(in) :: point(3), normal(3), radius, half_length, verts(3, *)
        integer, intent(out) :: iw
        type(error_type), intent(inout) :: err
        type(wall_type) :: w
        type(wall_type), allocatable :: tmp(:)
        character(len=200) :: m
        real(dp) :: nn
        iw = 0
        if (mat < 0 .or. mat > sim%nmat) then
            write(m, '(a,i0,a,i0,a)') 'wall material ', mat - 1, ' does not exist (there are ', &
                sim%nmat, '; use None for a rigid wall)'
            call raise(err, err_input, m)
            return
        end if
        w%kind = kind
        w%mat = mat
        select case (kind)
        case (wall_sphere)
            if (.not. all(ieee_is_finite(point))) then
                call raise(err, err_input, 'sphere wall: the centre must be finite')
                return
            end if
            if (.not. (ieee_is_finite(radius) .and. radius > 0.0_dp)) then
                write(m, '(a,es12.5,a)') 'sphere wall: radius = ', radius, &
                    ' must be finite and > 0'
                call raise(err, err_input, m)
                return
            end if
            w%p = point
            w%center = point
            w%radius = radius
            w%inside = inside /= 0
        case (wall_plane, wall_cylinder)
            nn = norm2(normal)
            if (.not. (all(ieee_is_finite(point)) .and. ieee_is_finite(nn)) .or. nn <= 0.0_dp) then
                call raise(err, err_input, 'wall: the point must be finite and the normal/axis ' &
                    // 'finite and non-zero')
                return
            end if
            w%p = point
            w%n = normal / nn
            w%center = point
            if (kind == wall_cylinder) then
                if (.not. (ieee_is_finite(radius) .and. radius > 0.0_dp)) then
                    write(m, '(a,es12.5,a)') 'cylinder wall: radius = ', radius, &
                        ' must be finite and > 0'
                    call raise(err, err_input, m)
                    return
                end if
                if (.not. (ieee_is_finite(half_length) .and. half_length >= 0.0_dp)) then
                    call raise(err, err_input, 'cylinder wall: half_length must be >= 0 ' &
                        // '(0 = infinite)')
                    return
                end if
                w%radius = radius
                w%half_length = half_length
                w%inside = inside /= 0
            end if
        case (wall_polygon)
            if (nv < 3) then
                call raise(err, err_input, 'polygon wall: at least 3 vertices are needed')
                return
            end if
            if (.not. all(ieee_is_finite(verts(:, 1:nv)))) then
                call raise(err, err_input, 'polygon wall: vertices must be finite')
                return
            end if
            call wall_set_polygon(w, nv, verts(:, 1:nv))
            if (.not. wall_polygon_ok(w, 1.0e-9_dp, m)) then
                call raise(err, err_input, 'polygon wall: ' // trim(m))
                return
            end if
            w%center = w%p
        case default
            write(m, '(a,i0,a)') 'wall kind ', kind, &
                ' is unknown: 1 plane, 2 polygon, 3 cylinder, 4 sphere'
            call raise(err, err_input, m)
            return
        end select
        if (.not. allocated(sim%walls)) allocate(sim%walls(0))
        allocate(tmp(sim%nwall + 1))
        tmp(1:sim%nwall) = sim%walls(1:sim%nwall)
        tmp(sim%nwall + 1) = w
        call move_alloc(tmp, sim%walls)
        sim%nwall = sim%nwall + 1
        iw = sim%nwall
        ! the new wall needs candidates: rebuild before the next force phase
        sim%cards_valid = .false.
        sim%forces_valid = .false.
    end subroutine sim_add_wall

    !> Prescribed motion of wall iw: translation velocity vel [m/s] and angular velocity
    !! omega [rad/s] about the axis through center [m]. Can change between run chunks.
    subroutine sim_set_wall_motion(sim, iw, vel, omega, center, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: iw
        real(dp), intent(in) :: vel(3), omega(3), center(3)
        type(error_type), intent(inout) :: err
        character(len=100) :: m
        if (iw < 1 .or. iw > sim%nwall) then
            write(m, '(a,i0,a,i0,a)') 'wall ', iw - 1, ' does not exist (there are ', sim%nwall, ')'
            call raise(err, err_input, m)
            return
        end if
        if (.not. (all(ieee_is_finite(vel)) .and. all(ieee_is_finite(omega)) &
            .and. all(ieee_is_finite(center)))) then
            call raise(err, err_input, 'wall motion: velocity, angular velocity and centre ' &
                // 'must be finite')
            return
        end if
        sim%walls(iw)%vel = vel
        sim%walls(iw)%omega = omega
        sim%walls(iw)%center = center
    end subroutine sim_set_wall_motion

    !> Sub-regions of the internal division (nx * ny * nz; 1 1 1 = undivided).
    subroutine sim_set_regions(sim, nx, ny, nz, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: nx, ny, nz
        type(error_type), intent(inout) :: err
        if (nx < 1 .or. ny < 1 .or. nz < 1) then
            call raise(err, err_input, 'region counts must be >= 1 along each axis')
            return
        end if
        sim%div%nx = nx
        sim%div%ny = ny
        sim%div%nz = nz
        sim%div%nreg = nx * ny * nz
        ! the working buffers follow the division: rebuild at the next step
        sim%cards_valid = .false.
        if (sim%div%nreg == 1) call division_free(sim%div)
    end subroutine sim_set_regions

    !> The step dt [s], skin [m], the overlap guard and tolerance (fractions of the
    !! smaller radius) and whether dt is checked against the critical step. A new skin
    !! invalidates the candidates.
    subroutine sim_set_settings(sim, dt, skin, max_overlap, initial_overlap, check_dt, err)
        type(sim_type), intent(inout) :: sim
        real(dp), intent(in) :: dt, skin, max_overlap, initial_overlap
        logical, intent(in) :: check_dt
        type(error_type), intent(inout) :: err
        character(len=200) :: m
        if (.not. (ieee_is_finite(max_overlap) .and. max_overlap > 0.0_dp .and. &
                ieee_is_finite(initial_overlap) .and. initial_overlap >= 0.0_dp)) then
            write(m, '(a,es12.5,a,es12.5,a)') 'max_overlap = ', max_overlap, &
                ' must be finite and > 0, initial_overlap = ', initial_overlap, &
                ' finite and >= 0'
            call raise(err, err_input, m)
            return
        end if
        sim%dt = dt
        if (skin /= sim%skin) call invalidate_cards(sim)
        sim%skin = skin
        sim%max_overlap = max_overlap
        sim%initial_overlap = initial_overlap
        sim%check_dt = check_dt
    end subroutine sim_set_settings

    !> Body forces: uniform gravity g [m/s^2]; central gravity towards center [m] with
    !! mu = G M [m^3/s^2] when central. A change during a run changes the potential
    !! energy: it is booked as external input.
    subroutine sim_set_body_forces(sim, g, central, center, mu, err)
        type(sim_type), intent(inout) :: sim
        real(dp), intent(in) :: g(3), center(3), mu
        logical, intent(in) :: central
        type(error_type), intent(inout) :: err
        real(dp) :: e0
        if (.not. (all(ieee_is_finite(g)) .and. all(ieee_is_finite(center)) &
                .and. ieee_is_finite(mu) .and. mu >= 0.0_dp)) then
            call raise(err, err_input, 'body forces: gravity and centre must be finite, ' &
                // 'mu finite and >= 0')
            return
        end if
        e0 = 0.0_dp
        if (sim%ledger_set) e0 = sim_energy_now(sim)
        sim%bf%g = g
        sim%bf%central = central
        sim%bf%center = center
        sim%bf%mu = mu
        if (sim%ledger_set) sim%acc(e_external) = sim%acc(e_external) + sim_energy_now(sim) - e0
    end subroutine sim_set_body_forces

    !> The energy guard on (stop a run whose kinetic energy exceeds what came in) or off.
    subroutine sim_set_energy_guard(sim, on)
        type(sim_type), intent(inout) :: sim
        logical, intent(in) :: on
        sim%energy_guard = on
    end subroutine sim_set_energy_guard

    !> The pair kernel: batched (the vectorised law, default) or the scalar one. The
    !! batched one needs the cards' owners in their flags, which hold particle indices
    !! below 2^29: above that, and in scenes with rolling friction, pairs take the scalar
    !! law (hidem_forces).
    subroutine sim_set_kernel(sim, batched)
        type(sim_type), intent(inout) :: sim
        logical, intent(in) :: batched
        sim%model%batch = batched
    end subroutine sim_set_kernel

    !> Steps between spatial sorts of the particles and compactions of the cards (0: never).
    subroutine sim_set_sort(sim, every, err)
        type(sim_type), intent(inout) :: sim
        integer(i8), intent(in) :: every
        type(error_type), intent(inout) :: err
        if (every < 0) then
            call raise(err, err_input, 'sort_every must be >= 0')
            return
        end if
        sim%sort_every = every
    end subroutine sim_set_sort

    !> Rotation: -1 integrate it when friction or rolling friction needs it (default),
    !! 0 never (a frictional scene without rotation), 1 always.
    subroutine sim_set_rotation(sim, mode, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: mode
        type(error_type), intent(inout) :: err
        if (mode < -1 .or. mode > 1) then
            call raise(err, err_input, 'rotation mode must be -1 (auto), 0 (off) or 1 (on)')
            return
        end if
        sim%rotation_mode = mode
        sim%prepared = .false.
    end subroutine sim_set_rotation

    !> Threads that compute the sub-regions at once (>= 1); results do not depend on it.
    subroutine sim_set_threads(sim, nthreads, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: nthreads
        type(error_type), intent(inout) :: err
        if (nthreads < 1) then
            call raise(err, err_input, 'threads must be >= 1')
            return
        end if
        sim%threads = nthreads
    end subroutine sim_set_threads

    !> Periodic boundaries (hidem_periodic) on the axes axis, box [lo, hi] [m]; the
    !! candidates are rebuilt at the next step. Refused (nothing changed) for a bad box.
    subroutine sim_set_periodic(sim, axis, lo, hi, err)
        type(sim_type), intent(inout) :: sim
        logical, intent(in) :: axis(3)
        real(dp), intent(in) :: lo(3), hi(3)
        type(error_type), intent(inout) :: err
        call periodic_set(sim%per, axis, lo, hi, err)
        if (err%code == 0) call invalidate_cards(sim)
    end subroutine sim_set_periodic

    !> Lees-Edwards shear rate [1/s] (flow along x, gradient along y; 0: off).
    subroutine sim_set_shear(sim, rate, err)
        type(sim_type), intent(inout) :: sim
        real(dp), intent(in) :: rate
        type(error_type), intent(inout) :: err
        call periodic_set_shear(sim%per, rate, err)
        if (err%code == 0) call invalidate_cards(sim)
    end subroutine sim_set_shear

    !> The periodic image counts img(3, n) in the user's order (zero where none).
    subroutine sim_get_images(sim, n, img)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: n
        integer(i4), intent(out) :: img(3, n)
        integer :: u
        integer :: i, q(3)
        real(dp) :: x(3), v(3)
        img = 0
        if (.not. sim%per%on) return
        if (allocated(sim%per%img)) then
            do u = 1, min(n, size(sim%per%img, 2))
                img(:, u) = sim%per%img(:, u)
            end do
        end if
        ! the wraps the next rebuild makes (sim_periodic_view shows them already)
        do i = 1, min(n, sim%p%n)
            x = sim%p%pos(:, i)
            v = sim%p%vel(:, i)
            call periodic_view(sim%per, x, v, q)
            img(:, sim%p%uidx(i)) = img(:, sim%p%uidx(i)) + q
        end do
    end subroutine sim_get_images

    !> Periodic runs: positions (field 1) or velocities (field 2) values(3, n), read in the
    !! user's order, as the next wrap leaves them (inside the box; Lees-Edwards: the x
    !! velocity of a particle past a y face remapped); between rebuilds a particle may be
    !! past a face by less than skin / 2 in the core.
    subroutine sim_periodic_view(sim, field, n, values)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: field, n
        real(dp), intent(inout) :: values(3, n)
        integer :: i, u, q(3)
        real(dp) :: x(3), v(3)
        if (.not. sim%per%on .or. (field /= 1 .and. field /= 2)) return
        do i = 1, min(n, sim%p%n)
            u = sim%p%uidx(i)
            x = sim%p%pos(:, i)
            v = sim%p%vel(:, i)
            call periodic_view(sim%per, x, v, q)
            if (field == 1) then
                values(:, u) = x
            else
                values(:, u) = v
            end if
        end do
    end subroutine sim_periodic_view
end module hidem_simulation
