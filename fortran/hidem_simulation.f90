!> One simulation: particles, materials, cards, walls, body forces, division, and the
!! time step in its phases (first half kick, candidate check, forces, second half kick).
module hidem_simulation
    use hidem_kinds, only: dp, i4, i8, i1, pi
    use hidem_errors, only: error_type, raise, err_input, err_unstable, err_memory, err_state
    use hidem_materials, only: material_type, pair_type, build_pair_table, law_linear, law_hertz, &
        harmonic_mean, linear_zeta_from_restitution
    use hidem_particles, only: particles_type, particles_allocate, particles_bytes, particles_bounds, &
        particles_reserve
    use hidem_cards, only: card_ptr_type, card_pool_type, card_type, pool_init, pool_free, &
        chain_merge, chain_release, pool_bytes, card_bytes
    use hidem_cells, only: cells_type, cells_build, cells_free, cells_candidates, cells_bytes
    use hidem_walls, only: wall_type, wall_plane, wall_polygon, wall_cylinder, wall_sphere, &
        wall_gap, wall_move, wall_set_polygon, wall_polygon_ok
    use hidem_contact, only: contact_model_type, contact_force
    use hidem_sort, only: spatial_sort
    use hidem_walls, only: wall_contact, wall_velocity_at, cross
    use hidem_forces, only: force_tally_type, buffer_forces, buffer_elastic_energy, tally_reset
    use hidem_integrator, only: body_force_type, first_half_kick, second_half_kick, &
        potential_energy
    use hidem_division, only: division_type, buffer_type, boundary_message_type, &
        division_plan, division_free, buffer_gather, buffer_reserve, division_bytes, &
        buffer_bytes, halo_gather, halo_pack, max_halo, message_reserve, message_deliver, &
        halo_clear, division_segments
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    !$ use omp_lib, only: omp_get_num_procs, omp_get_thread_num
    implicit none
    private

    public :: sim_type, sim_reset, sim_set_materials, sim_set_law, sim_set_particles
    public :: hidem_malloc_policy, sim_begin_particles, sim_put_particles, sim_end_particles
    public :: sim_add_wall, sim_set_wall_motion, sim_prepare, sim_advance
    public :: sim_energies, sim_critical_dt, sim_rebuild, sim_forces, sim_set_regions
    public :: sim_memory, sim_energy_now, n_energies, sim_card_count, sim_cards, sim_contacts
    public :: sim_check_overlaps, sim_memory_estimate, sim_settings_pack, sim_settings_unpack, n_iset, n_rset
    public :: e_kinetic, e_rotational, e_elastic, e_potential, e_damping, e_friction
    public :: e_boundary, e_external, e_reference, e_closure

    !> Indices of the energy ledger [J].
    integer, parameter :: e_kinetic = 1, e_rotational = 2, e_elastic = 3, e_potential = 4
    integer, parameter :: e_damping = 5, e_friction = 6, e_boundary = 7, e_external = 8
    integer, parameter :: e_reference = 9, e_closure = 10, n_energies = 10
    !> Sizes of the packed settings (sim_settings_pack)
    integer, parameter :: n_iset = 16, n_rset = 32

    type :: sim_type
        type(particles_type) :: p
        integer :: nmat = 0
        type(material_type), allocatable :: mats(:)
        type(pair_type), allocatable :: pairs(:, :)        !< (0:nmat, 1:nmat)
        type(contact_model_type) :: model
        type(card_pool_type) :: pool
        type(card_ptr_type), allocatable :: heads(:)       !< chain of each particle
        integer :: nwall = 0
        type(wall_type), allocatable :: walls(:)
        type(body_force_type) :: bf
        type(division_type) :: div
        type(buffer_type) :: buf
        type(boundary_message_type) :: msg
        real(dp) :: dt = 0.0_dp               !< time step [s]
        real(dp) :: skin = 0.0_dp             !< Verlet skin [m]
        real(dp) :: time = 0.0_dp             !< simulated time [s]
        integer(i8) :: step = 0
        integer(i8) :: nrebuild = 0
        integer(i8) :: cards_added = 0, cards_removed = 0
        logical :: rotation = .true.          !< integrate rotations (friction or rolling)
        integer :: rotation_mode = -1         !< -1: when friction or rolling needs it, 0 off, 1 on
        integer :: threads = 1                !< threads over the sub-regions (OpenMP builds)
        logical :: prepared = .false.
        logical :: cards_valid = .false.
        logical :: forces_valid = .false.
        logical :: check_dt = .true.          !< refuse dt above the critical step
        real(dp) :: dt_checked = -1.0_dp      !< the last dt found below the critical step [s]
        real(dp) :: max_overlap = 0.5_dp      !< guard: overlap / min radius that stops a run
        real(dp) :: initial_overlap = 0.01_dp !< allowed overlap / min radius at the start
        logical :: energy_guard = .true.      !< stop when kinetic energy exceeds the input
        real(dp) :: pe0 = 0.0_dp              !< potential energy when the ledger started [J]
        integer(i8) :: sort_every = 1000      !< steps between spatial sorts (0: never)
        integer(i8) :: last_sort = -huge(1_i8) !< step of the last spatial sort
        real(dp) :: energy_floor = 0.0_dp     !< absolute slack of the energy guard [J]
        real(dp) :: acc(n_energies) = 0.0_dp  !< damping, friction, boundary, external, reference
        logical :: ledger_set = .false.
        integer(i8) :: npair = 0, nwallc = 0  !< touching contacts at the last force phase
        integer(i8) :: cells_peak = 0         !< bytes of the largest transient cells
        real(dp) :: box_lo(3) = 0.0_dp, box_hi(3) = 0.0_dp !< particle bounding box at the last rebuild [m]
        integer(i4), allocatable :: cand(:), candl(:)
    end type sim_type

    interface
        !> hidem_malloc.c: large arrays go back to the system when freed (glibc).
        subroutine hidem_malloc_policy() bind(c, name='hidem_malloc_policy')
        end subroutine hidem_malloc_policy
    end interface

contains

    !> Return the simulation to its empty state, freeing everything.
    subroutine sim_reset(sim)
        type(sim_type), intent(inout) :: sim
        integer :: i
        if (allocated(sim%heads)) then
            do i = 1, size(sim%heads)
                sim%heads(i)%p => null()
            end do
            deallocate(sim%heads)
        end if
        call pool_free(sim%pool)
        call division_free(sim%div)
        if (allocated(sim%walls)) deallocate(sim%walls)
        if (allocated(sim%mats)) deallocate(sim%mats)
        if (allocated(sim%pairs)) deallocate(sim%pairs)
        sim%nwall = 0
        sim%nmat = 0
        sim%p%n = 0
        sim%step = 0
        sim%time = 0.0_dp
        sim%prepared = .false.
        sim%cards_valid = .false.
        sim%forces_valid = .false.
        sim%ledger_set = .false.
    end subroutine sim_reset

    !> Materials from props(8, nmat): E [Pa], nu, rho [kg/m^3], e, mu, mu_r, kn [N/m],
    !! kt/kn. Refused (nothing changed) when a value is out of range.
    subroutine sim_set_materials(sim, nmat, props, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: nmat
        real(dp), intent(in) :: props(8, nmat)
        type(error_type), intent(inout) :: err
        integer :: k
        character(len=160) :: m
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

    subroutine update_masses(sim)
        type(sim_type), intent(inout) :: sim
        integer :: i
        do i = 1, sim%p%n
            sim%p%mass(i) = (4.0_dp / 3.0_dp) * pi * sim%p%radius(i)**3 &
                * sim%mats(sim%p%mat(i))%density
            sim%p%inertia(i) = 0.4_dp * sim%p%mass(i) * sim%p%radius(i)**2
        end do
    end subroutine update_masses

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
        integer :: stat
        call check_particle_count(sim, n, err)
        if (err%code /= 0) return
        call release_cards(sim)
        call particles_allocate(sim%p, n, stat, cap)
        if (stat == 0) then
            if (allocated(sim%heads)) deallocate(sim%heads)
            allocate(sim%heads(max(n, 1)), stat=stat)
        end if
        if (stat /= 0) then
            call raise(err, err_memory, 'cannot allocate the particle arrays')
            sim%p%n = 0
            return
        end if
        sim%cards_valid = .false.
        sim%forces_valid = .false.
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

    subroutine release_cards(sim)
        type(sim_type), intent(inout) :: sim
        integer :: i
        if (allocated(sim%heads)) then
            do i = 1, size(sim%heads)
                sim%heads(i)%p => null()
            end do
        end if
        call pool_free(sim%pool)
        sim%cards_valid = .false.
    end subroutine release_cards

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

    !> Critical time step [s]: the largest dt at which velocity Verlet still integrates the
    !! stiffest contacts of the scene stably, with the damping and dense packings included
    !! (docs/stability.md: derivation, safety margins and the measured thresholds).
    !!
    !!   dtc = min over particle materials b and their partners a (the materials of other
    !!         particles, of the walls, or a rigid wall) of  D(e_ab) * t_ab,  with
    !!   D(e) = sqrt(1 + 16 zeta^2) - 4 zeta,  zeta of the clipped linear law for e
    !!         (hidem_materials' linear_zeta_from_restitution):
    !!         the stiffest mode of a dense packing (measured on a compressed FCC block in
    !!         a box: 12 contacts per sphere plus walls) has omega^2 ~ 16 k / m and modal
    !!         damping 4 zeta; Verlet with the dashpot on the half-step velocity is stable
    !!         for omega dt < 2 (sqrt(1 + zeta_m^2) - zeta_m). D = 1 for e = 1.
    !!   linear: t_ab = (1/2) sqrt(m_b / k_ab), k_ab = max(kn, 3.5 kt) * (1 + 5.6 mu_r^2)
    !!         (3.5 kt: translation plus rotation of a sphere under a tangential spring;
    !!         5.6 mu_r^2 kn: the rolling spring), m_b the smallest particle of material b.
    !!   Hertz:  t_ab = min(T_R(b) / sqrt(1 + 5.6 mu_r^2), (1/2) sqrt(m_b / k_ab(delta))),
    !!         T_R the Rayleigh time pi r sqrt(rho/G) / (0.1631 nu + 0.8766) of the smallest
    !!         particle of b (Li et al. 2005), k(delta) = 2 E* sqrt(R* delta) (1 + 5.6 mu_r^2) the
    !!         Hertz tangent stiffness at each overlap present now (from the cards, or
    !!         from a transient cell search while they are not valid), and at the peak
    !!         overlap of an impact at the
    !!         highest closing speed present, delta = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)
    !!         (Johnson 1985, eq. 11.22), v = 2 max|v_i| between particles and
    !!         max|v_i| + the fastest wall point against walls.
    !! The speeds and overlaps are those of the moment of the call (dt="auto" resolves it
    !! when a run starts). Huge without particles.
    function sim_critical_dt(sim) result(dtc)
        type(sim_type), intent(in) :: sim
        real(dp) :: dtc
        integer :: i, a, b, w, nm, ncand, k2, stat
        integer(i4) :: dummy(1)
        integer(i4), allocatable :: cand(:), candl(:)
        type(cells_type) :: cells
        real(dp) :: g, t, k, vmax, vwall, lever, rmax, rs, ms
        real(dp), allocatable :: rmin(:), mmin(:), estar(:, :), dfac(:, :), rollf(:, :)
        logical, allocatable :: partner(:)
        type(card_type), pointer :: c
        dtc = huge(1.0_dp)
        if (sim%p%n == 0 .or. sim%nmat == 0) return
        nm = sim%nmat
        allocate(rmin(0:nm), mmin(0:nm), partner(0:nm))
        allocate(estar(0:nm, nm), dfac(0:nm, nm), rollf(0:nm, nm))
        rmin = huge(1.0_dp)
        mmin = huge(1.0_dp)
        partner = .false.
        vmax = 0.0_dp
        rmax = 0.0_dp
        do i = 1, sim%p%n
            b = sim%p%mat(i)
            rmin(b) = min(rmin(b), sim%p%radius(i))
            mmin(b) = min(mmin(b), sim%p%mass(i))
            partner(b) = .true.
            vmax = max(vmax, norm2(sim%p%vel(:, i)))
            rmax = max(rmax, sim%p%radius(i))
        end do
        vwall = 0.0_dp
        do w = 1, sim%nwall
            partner(sim%walls(w)%mat) = .true.
            lever = 0.0_dp
            if (any(sim%walls(w)%omega /= 0.0_dp)) then
                do i = 1, sim%p%n
                    lever = max(lever, norm2(sim%p%pos(:, i) - sim%walls(w)%center))
                end do
                lever = lever + rmax
            end if
            vwall = max(vwall, norm2(sim%walls(w)%vel) + norm2(sim%walls(w)%omega) * lever)
        end do
        ! pair tables of the combining rules (as hidem_materials' build_pair_table, whose
        ! damping from restitution is a numerical solve too costly for this estimate)
        do b = 1, nm
            do a = 0, nm
                if (a == 0) then
                    estar(a, b) = sim%mats(b)%young / (1.0_dp - sim%mats(b)%poisson**2)
                    dfac(a, b) = damp_factor(sim%mats(b)%restitution)
                    rollf(a, b) = 1.0_dp + 5.6_dp * sim%mats(b)%rolling_friction**2
                else
                    estar(a, b) = 1.0_dp / ((1.0_dp - sim%mats(b)%poisson**2) / sim%mats(b)%young &
                        + (1.0_dp - sim%mats(a)%poisson**2) / sim%mats(a)%young)
                    dfac(a, b) = damp_factor(sqrt(sim%mats(a)%restitution * sim%mats(b)%restitution))
                    rollf(a, b) = 1.0_dp + 5.6_dp * sim%mats(a)%rolling_friction &
                        * sim%mats(b)%rolling_friction
                end if
            end do
        end do
        do b = 1, nm
            if (rmin(b) >= huge(1.0_dp)) cycle
            if (sim%model%law == law_hertz) then
                g = sim%mats(b)%young / (2.0_dp * (1.0_dp + sim%mats(b)%poisson))
                t = pi * rmin(b) * sqrt(sim%mats(b)%density / g) &
                    / (0.1631_dp * sim%mats(b)%poisson + 0.8766_dp)
                do a = 0, nm
                    if (.not. partner(a)) cycle
                    dtc = min(dtc, dfac(a, b) * t / sqrt(rollf(a, b)))
                    ! the impact at the highest closing speed: against the smallest
                    ! particle of a, or against a wall of material a
                    if (a > 0 .and. rmin(a) < huge(1.0_dp) .and. vmax > 0.0_dp) then
                        rs = rmin(a) * rmin(b) / (rmin(a) + rmin(b))
                        ms = mmin(a) * mmin(b) / (mmin(a) + mmin(b))
                        call impact(ms, rs, 2.0_dp * vmax, a, b)
                    end if
                    do w = 1, sim%nwall
                        if (sim%walls(w)%mat == a .and. vmax + vwall > 0.0_dp) then
                            call impact(mmin(b), rmin(b), vmax + vwall, a, b)
                            exit
                        end if
                    end do
                end do
            else
                k = 0.0_dp
                do a = 0, nm
                    k = max(k, pair_kn(a, b), 3.5_dp * pair_kt(a, b))
                end do
                t = 0.5_dp * sqrt(mmin(b) / (k * rollf(0, b)))
                do a = 0, nm
                    if (partner(a)) dtc = min(dtc, dfac(a, b) * t)
                end do
            end if
        end do
        ! Hertz: the largest overlaps now, contact by contact (from the cards when they
        ! are valid, else from a transient cell search: before the first run only)
        if (sim%model%law == law_hertz) then
            if (sim%cards_valid .and. allocated(sim%heads)) then
                do i = 1, sim%p%n
                    c => sim%heads(i)%p
                    do while (associated(c))
                        if (c%j > 0) then
                            call pair_overlap(i, int(c%j))
                        else if (c%j < 0) then
                            call wall_overlap(i, int(-c%j))
                        end if
                        c => c%next
                    end do
                end do
            else
                call cells_build(cells, sim%p%n, sim%p%pos, sim%p%radius, 0.0_dp, stat)
                if (stat == 0) then
                    allocate(cand(64), candl(64))
                    do i = 1, sim%p%n
                        ncand = 0
                        call cells_candidates(cells, i, sim%p%pos, sim%p%radius, 0.0_dp, &
                            dummy, .true., ncand, cand, candl)
                        do k2 = 1, ncand
                            call pair_overlap(i, int(cand(k2)))
                        end do
                        do w = 1, sim%nwall
                            call wall_overlap(i, w)
                        end do
                    end do
                    call cells_free(cells)
                end if
            end if
        end if
    contains
        subroutine pair_overlap(ii, jj)
            integer, intent(in) :: ii, jj
            real(dp) :: dd
            dd = sim%p%radius(ii) + sim%p%radius(jj) - norm2(sim%p%pos(:, ii) - sim%p%pos(:, jj))
            if (dd > 0.0_dp) call stiff(min(sim%p%mass(ii), sim%p%mass(jj)), &
                estar(sim%p%mat(jj), sim%p%mat(ii)), sim%p%radius(ii) * sim%p%radius(jj) &
                / (sim%p%radius(ii) + sim%p%radius(jj)), dd, sim%p%mat(jj), sim%p%mat(ii))
        end subroutine pair_overlap
        subroutine wall_overlap(ii, ww)
            integer, intent(in) :: ii, ww
            real(dp) :: dd
            dd = -wall_gap(sim%walls(ww), sim%p%pos(:, ii), sim%p%radius(ii))
            if (dd > 0.0_dp) call stiff(sim%p%mass(ii), estar(sim%walls(ww)%mat, sim%p%mat(ii)), &
                sim%p%radius(ii), dd, sim%walls(ww)%mat, sim%p%mat(ii))
        end subroutine wall_overlap
        !> Peak overlap of a Hertz impact of m* mm [kg], R* rr [m] at closing speed vv
        !! [m/s] (Johnson 1985, 11.22), then its dense-packing step.
        subroutine impact(mm, rr, vv, aa, bb)
            real(dp), intent(in) :: mm, rr, vv
            integer, intent(in) :: aa, bb
            real(dp) :: dd
            dd = (15.0_dp * mm * vv * vv / (16.0_dp * estar(aa, bb) * sqrt(rr)))**0.4_dp
            call stiff(mmin(bb), estar(aa, bb), rr, dd, aa, bb)
        end subroutine impact
        !> The dense-packing step of a Hertz contact of overlap dd [m]: min into dtc.
        subroutine stiff(mm, ee, rr, dd, aa, bb)
            real(dp), intent(in) :: mm, ee, rr, dd
            integer, intent(in) :: aa, bb
            real(dp) :: kk
            kk = 2.0_dp * ee * sqrt(rr * dd) * rollf(aa, bb)
            if (kk > 0.0_dp) dtc = min(dtc, dfac(aa, bb) * 0.5_dp * sqrt(mm / kk))
        end subroutine stiff
        !> D(e) = sqrt(1 + 16 zeta^2) - 4 zeta (see above).
        real(dp) function damp_factor(e)
            real(dp), intent(in) :: e
            real(dp) :: z
            if (e >= 1.0_dp) then
                damp_factor = 1.0_dp
            else
                z = linear_zeta_from_restitution(e)
                damp_factor = sqrt(1.0_dp + 16.0_dp * z * z) - 4.0_dp * z
            end if
        end function damp_factor
        real(dp) function pair_kn(aa, bb)
            integer, intent(in) :: aa, bb
            if (aa == 0) then
                pair_kn = sim%mats(bb)%kn
            else
                pair_kn = harmonic_mean(sim%mats(aa)%kn, sim%mats(bb)%kn)
            end if
        end function pair_kn
        real(dp) function pair_kt(aa, bb)
            integer, intent(in) :: aa, bb
            pair_kt = sim%mats(bb)%kn * sim%mats(bb)%kt_ratio
            if (aa /= 0) pair_kt = harmonic_mean(sim%mats(aa)%kn * sim%mats(aa)%kt_ratio, &
                pair_kt)
        end function pair_kt
    end function sim_critical_dt

    !> Make the simulation ready to step: pair table, contact model, card pool, the
    !! time-step check, candidates and the forces of the current state (with the initial
    !! overlap check). Refused with nothing changed in the particle state.
    subroutine sim_prepare(sim, err)
        type(sim_type), intent(inout) :: sim
        type(error_type), intent(inout) :: err
        integer :: nhist, a, b
        logical :: has_t, has_r
        real(dp) :: dtc
        character(len=400) :: m
        if (sim%nmat < 1) then
            call raise(err, err_state, 'no materials are set')
            return
        end if
        if (.not. (ieee_is_finite(sim%dt) .and. sim%dt > 0.0_dp)) then
            write(m, '(a,es12.5,a)') 'time step dt = ', sim%dt, ' must be finite and > 0'
            call raise(err, err_input, m)
            return
        end if
        if (.not. (ieee_is_finite(sim%skin) .and. sim%skin > 0.0_dp)) then
            write(m, '(a,es12.5,a)') 'skin = ', sim%skin, ' m must be finite and > 0'
            call raise(err, err_input, m)
            return
        end if
        ! the step is checked when a run starts and whenever it changes (not again at every
        ! chunk: the estimate follows speeds and overlaps, and a run in progress is watched
        ! by the guards)
        if (sim%check_dt .and. (.not. sim%ledger_set .or. sim%dt /= sim%dt_checked)) then
            dtc = sim_critical_dt(sim)
            if (sim%dt > dtc) then
                write(m, '(a,es12.5,a,es12.5,a,a)') 'time step dt = ', sim%dt, &
                    ' s is above the critical step ', dtc, ' s of the stiffest contact ', &
                    '(use dt <= 0.2 of it, or dt="auto")'
                call raise(err, err_input, m)
                return
            end if
            sim%dt_checked = sim%dt
        end if
        if (.not. sim%prepared) then
            if (allocated(sim%pairs)) deallocate(sim%pairs)
            allocate(sim%pairs(0:sim%nmat, 1:sim%nmat))
            call build_pair_table(sim%mats, sim%model%law, sim%pairs)
            has_t = .false.
            has_r = .false.
            do b = 1, sim%nmat
                do a = 0, sim%nmat
                    has_t = has_t .or. sim%pairs(a, b)%mu > 0.0_dp
                    has_r = has_r .or. sim%pairs(a, b)%mur > 0.0_dp
                end do
            end do
            nhist = 0
            sim%model%tangential = has_t
            sim%model%rolling = has_r
            sim%model%it = 1
            if (has_t) nhist = 3
            sim%model%ir = nhist + 1
            if (has_r) nhist = nhist + 3
            if (nhist /= sim%model%nhist .or. .not. allocated(sim%pool%blocks)) then
                ! a different history layout: cards start afresh (only before any step)
                call release_cards(sim)
                call pool_init(sim%pool, nhist)
            end if
            sim%model%nhist = nhist
            select case (sim%rotation_mode)
            case (0)
                sim%rotation = .false.
            case (1)
                sim%rotation = .true.
            case default
                sim%rotation = has_t .or. has_r
            end select
            sim%prepared = .true.
        end if
        if (.not. sim%cards_valid) then
            call sim_rebuild(sim, err)
            if (err%code /= 0) return
        end if
        if (.not. sim%forces_valid) then
            ! at the start the initial overlap tolerance applies; after the script changed
            ! the state of a run in progress, the guard's limit
            if (sim%ledger_set) then
                call sim_forces(sim, .false., sim%max_overlap, 'after the state was set', err)
            else
                call sim_forces(sim, .false., sim%initial_overlap, 'at the start', err)
            end if
            if (err%code /= 0) return
            sim%forces_valid = .true.
        end if
        if (.not. sim%ledger_set) then
            sim%acc = 0.0_dp
            sim%acc(e_reference) = sim_energy_now(sim)
            sim%pe0 = potential_energy(sim%bf, sim%p)
            sim%ledger_set = .true.
        end if
        call set_energy_floor(sim)
    end subroutine sim_prepare

    !> The energy guard's absolute slack: 1e-3 of the energy of lifting every particle by
    !! the largest diameter in the body forces (at least 1 m/s^2), an energy scale that
    !! does not depend on where the origin of the potential is.
    subroutine set_energy_floor(sim)
        type(sim_type), intent(inout) :: sim
        real(dp) :: scale, g, d2
        integer :: n, i
        n = sim%p%n
        if (n == 0) return
        g = norm2(sim%bf%g)
        if (sim%bf%central) then
            ! the nearest particle to the centre, in a loop: an array expression here
            ! made a (3, n) temporary, the largest transient of a central-gravity run
            d2 = huge(1.0_dp)
            do i = 1, n
                d2 = min(d2, sum((sim%p%pos(:, i) - sim%bf%center)**2))
            end do
            g = g + sim%bf%mu / max(d2, tiny(1.0_dp))
        end if
        scale = sum(sim%p%mass(1:n)) * max(g, 1.0_dp) * 2.0_dp * maxval(sim%p%radius(1:n))
        sim%energy_floor = 1.0e-3_dp * scale
    end subroutine set_energy_floor

    !> Candidate rebuild: (per region) gather, transient cells, merge the cards, free cells.
    subroutine sim_rebuild(sim, err)
        type(sim_type), intent(inout) :: sim
        type(error_type), intent(inout) :: err
        type(cells_type) :: cells
        integer :: i, r, li, w, ncand, nrem, nadd, stat, k, k0
        integer(i4) :: dummy(1)
        real(dp) :: rmax

        if (.not. allocated(sim%cand)) allocate(sim%cand(64), sim%candl(64))
        nrem = 0
        nadd = 0
        if (sim%p%n == 0) then
            sim%cards_valid = .true.
            return
        end if
        ! spatial sort: particles in row order of cells about a diameter wide, cards
        ! compacted in walk order (hidem_sort); skipped when it fails for memory
        if (sim%sort_every > 0 .and. sim%step - sim%last_sort >= sim%sort_every) then
            call spatial_sort(sim%p, sim%heads, sim%pool, &
                2.0_dp * sum(sim%p%radius(1:sim%p%n)) / sim%p%n, stat)
            sim%last_sort = sim%step
        end if
        if (sim%div%nreg <= 1) then
            call cells_build(cells, sim%p%n, sim%p%pos, sim%p%radius, sim%skin, stat)
            if (stat /= 0) then
                call raise(err, err_memory, 'cannot allocate the cells of the candidate rebuild')
                return
            end if
            sim%cells_peak = max(sim%cells_peak, cells_bytes(sim%p%n))
            do i = 1, sim%p%n
                call wall_candidates(sim, sim%p%pos(:, i), sim%p%radius(i), ncand)
                call cells_candidates(cells, i, sim%p%pos, sim%p%radius, sim%skin, dummy, &
                    .true., ncand, sim%cand, sim%candl)
                call chain_merge(sim%pool, sim%heads(i), ncand, sim%cand, sim%candl, nrem, &
                    nadd, stat)
                if (stat /= 0) exit
            end do
            call cells_free(cells)
        else
            rmax = maxval(sim%p%radius(1:sim%p%n))
            call division_plan(sim%div, sim%p%n, sim%p%pos, 2.0_dp * rmax + sim%skin, stat)
            if (stat == 0) call buffer_reserve(sim%buf, sim%div%maxbuf, stat)
            if (stat == 0) call particles_reserve(sim%p, sim%p%n + max_halo(sim%div), stat)
            if (stat /= 0) then
                call raise(err, err_memory, 'cannot allocate the division and its buffer')
                return
            end if
            do r = 1, sim%div%nreg
                call buffer_gather(sim%div, r, sim%p, sim%buf)
                if (sim%buf%nown == 0) cycle
                call cells_build(cells, sim%buf%nb, sim%buf%pos, sim%buf%radius, sim%skin, stat)
                if (stat /= 0) exit
                sim%cells_peak = max(sim%cells_peak, cells_bytes(sim%buf%nb))
                do li = 1, sim%buf%nown
                    i = sim%buf%gidx(li)
                    call wall_candidates(sim, sim%buf%pos(:, li), sim%buf%radius(li), ncand)
                    k0 = ncand
                    call cells_candidates(cells, li, sim%buf%pos, sim%buf%radius, sim%skin, &
                        sim%buf%gidx, .false., ncand, sim%cand, sim%candl)
                    ! a partner owned by this region is found at its own index, a halo
                    ! partner at its halo slot
                    do k = k0 + 1, ncand
                        if (sim%candl(k) <= sim%buf%nown) then
                            sim%candl(k) = sim%cand(k)
                        else
                            sim%candl(k) = sim%p%n + sim%candl(k) - sim%buf%nown
                        end if
                    end do
                    call chain_merge(sim%pool, sim%heads(i), ncand, sim%cand, sim%candl, nrem, &
                        nadd, stat)
                    if (stat /= 0) exit
                end do
                call cells_free(cells)
                if (stat /= 0) exit
            end do
        end if
        if (stat /= 0) then
            call raise(err, err_memory, 'out of memory while building contact cards')
            return
        end if
        sim%cards_added = sim%cards_added + nadd
        sim%cards_removed = sim%cards_removed + nrem
        sim%p%pos0(:, 1:sim%p%n) = sim%p%pos(:, 1:sim%p%n)
        do w = 1, sim%nwall
            sim%walls(w)%disp = 0.0_dp
        end do
        ! the bounding box of the particles at this rebuild (for the walls' lever arms)
        call particles_bounds(sim%p, sim%box_lo, sim%box_hi)
        sim%nrebuild = sim%nrebuild + 1
        sim%cards_valid = .true.
    end subroutine sim_rebuild

    !> Wall candidates of a sphere, as negative keys in ascending order.
    subroutine wall_candidates(sim, x, r, ncand)
        type(sim_type), intent(inout) :: sim
        real(dp), intent(in) :: x(3), r
        integer, intent(out) :: ncand
        integer :: w
        ncand = 0
        do w = sim%nwall, 1, -1
            if (wall_gap(sim%walls(w), x, r) < sim%skin) then
                ncand = ncand + 1
                sim%cand(ncand) = -w
                sim%candl(ncand) = 0
            end if
        end do
    end subroutine wall_candidates

    !> Force phase: contact forces and torques on every particle and wall. incr: advance
    !! the contact history and the energy accounts (false: evaluate only). limit: overlap
    !! / min radius beyond which the phase is an error; when says when, for the message.
    !! zeroed: the forces and torques are zero already (first_half_kick zeroes them as it
    !! reads them: one pass over the arrays fewer per step).
    subroutine sim_forces(sim, incr, limit, when, err, zeroed)
        type(sim_type), intent(inout) :: sim
        logical, intent(in) :: incr
        real(dp), intent(in) :: limit
        character(len=*), intent(in) :: when
        type(error_type), intent(inout) :: err
        logical, intent(in), optional :: zeroed
        logical :: clear
        type(force_tally_type) :: t
        type(force_tally_type), allocatable :: rt(:)
        integer :: r, w, nown, stat, nw, nreg, mh, nth, base
        integer(i4) :: dummy(1)
        real(dp), allocatable :: wf(:, :), wt(:, :), rwf(:, :, :), rwt(:, :, :)
        character(len=600) :: m

        call tally_reset(t)
        t%limit = limit
        clear = .true.
        if (present(zeroed)) clear = .not. zeroed
        if (clear) then
            sim%p%force(:, 1:sim%p%n) = 0.0_dp
            if (sim%rotation) sim%p%torque(:, 1:sim%p%n) = 0.0_dp
        end if
        nw = max(sim%nwall, 1)
        allocate(wf(3, nw), wt(3, nw))
        wf = 0.0_dp
        wt = 0.0_dp
        if (sim%p%n > 0) then
            if (sim%div%nreg <= 1) then
                call buffer_forces(sim%model, sim%pairs, sim%nmat, sim%pool, sim%heads, &
                    sim%walls, sim%p%n, .true., dummy, sim%p%pos, sim%p%vel, sim%p%omega, &
                    sim%p%radius, sim%p%mass, sim%p%mat, sim%p%force, sim%p%torque, &
                    sim%rotation, sim%dt, incr, t, sim%p%fixed, wf, wt, sim%p%n, 0)
            else
                ! the regions of a step are independent until the boundary message is
                ! delivered: they run on the threads there are, each with its own halo
                ! slots, and every sum is then taken in region order (the same result
                ! whatever the thread count)
                nreg = sim%div%nreg
                mh = max_halo(sim%div)
                nth = max(1, min(sim%threads, nreg))
                !$ nth = min(nth, omp_get_num_procs())
                stat = 0
                if (sim%p%cap < sim%p%n + nth * mh) &
                    call particles_reserve(sim%p, sim%p%n + nth * mh, stat)
                if (stat == 0) call message_reserve(sim%div, sim%msg, stat)
                if (stat == 0) allocate(rt(nreg), rwf(3, nw, nreg), rwt(3, nw, nreg), stat=stat)
                if (stat /= 0) then
                    call raise(err, err_memory, 'cannot allocate the halo slots')
                    return
                end if
                rwf = 0.0_dp
                rwt = 0.0_dp
                ! each region's runs of cards in the pool, for the batched law (after any
                ! change of the cards or the regions); without them (no memory) the
                ! regions take the scalar law, chain by chain (hidem_forces)
                if (sim%model%batch .and. .not. sim%model%rolling .and. &
                        .not. (sim%pool%owners .and. sim%div%segs)) &
                    call division_segments(sim%div, sim%pool, sim%heads, sim%p%n, stat)
                !$omp parallel do schedule(dynamic, 1) num_threads(nth) private(r, nown, base)
                do r = 1, nreg
                    call tally_reset(rt(r))
                    rt(r)%limit = limit
                    nown = sim%div%start(r + 1) - sim%div%start(r)
                    if (nown == 0) then
                        call halo_clear(sim%div, r, sim%msg)
                        cycle
                    end if
                    base = 0
                    !$ base = omp_get_thread_num() * mh
                    call halo_gather(sim%div, r, sim%p, sim%rotation, base)
                    if (sim%div%segs) then
                        call buffer_forces(sim%model, sim%pairs, sim%nmat, sim%pool, &
                            sim%heads, sim%walls, nown, .false., &
                            sim%div%members(sim%div%start(r) + 1:), sim%p%pos, sim%p%vel, &
                            sim%p%omega, sim%p%radius, sim%p%mass, sim%p%mat, sim%p%force, &
                            sim%p%torque, sim%rotation, sim%dt, incr, rt(r), sim%p%fixed, &
                            rwf(:, :, r), rwt(:, :, r), sim%p%n, base, &
                            sim%div%seg(:, sim%div%sstart(r) + 1:sim%div%sstart(r + 1)))
                    else
                        call buffer_forces(sim%model, sim%pairs, sim%nmat, sim%pool, &
                            sim%heads, sim%walls, nown, .false., &
                            sim%div%members(sim%div%start(r) + 1:), sim%p%pos, sim%p%vel, &
                            sim%p%omega, sim%p%radius, sim%p%mass, sim%p%mat, sim%p%force, &
                            sim%p%torque, sim%rotation, sim%dt, incr, rt(r), sim%p%fixed, &
                            rwf(:, :, r), rwt(:, :, r), sim%p%n, base)
                    end if
                    call halo_pack(sim%div, r, sim%p, sim%rotation, base, sim%msg)
                end do
                !$omp end parallel do
                call message_deliver(sim%msg, sim%p, sim%rotation)
                do r = 1, nreg
                    wf = wf + rwf(:, :, r)
                    wt = wt + rwt(:, :, r)
                    t%edamp = t%edamp + rt(r)%edamp
                    t%efric = t%efric + rt(r)%efric
                    t%wwall = t%wwall + rt(r)%wwall
                    t%npair = t%npair + rt(r)%npair
                    t%nwall = t%nwall + rt(r)%nwall
                    if (rt(r)%worst > t%worst) then
                        t%worst = rt(r)%worst
                        t%worst_i = rt(r)%worst_i
                        t%worst_j = rt(r)%worst_j
                    end if
                end do
            end if
        end if
        do w = 1, sim%nwall
            sim%walls(w)%force = wf(:, w)
            sim%walls(w)%torque = wt(:, w)
        end do
        sim%npair = t%npair
        sim%nwallc = t%nwall
        if (incr) then
            sim%acc(e_damping) = sim%acc(e_damping) + t%edamp
            sim%acc(e_friction) = sim%acc(e_friction) + t%efric
            sim%acc(e_boundary) = sim%acc(e_boundary) + t%wwall
        end if
        if (t%worst > limit) then
            if (t%worst_j > 0) then
                write(m, '(a,a,a,i0,a,i0,a,f8.4,a,f8.4,a)') 'overlap ', when, &
                    ': particles ', sim%p%id(t%worst_i), ' and ', sim%p%id(t%worst_j), &
                    ' overlap by ', t%worst, ' of the smaller radius (limit ', limit, ')'
            else
                write(m, '(a,a,a,i0,a,i0,a,f8.4,a,f8.4,a)') 'overlap ', when, &
                    ': particle ', sim%p%id(t%worst_i), ' and wall ', -t%worst_j - 1, &
                    ' overlap by ', t%worst, ' of its radius (limit ', limit, ')'
            end if
            if (incr) then
                call raise(err, err_unstable, trim(m) // '; the time step is too large ' &
                    // 'for the impact speeds or the contacts too soft: reduce dt (try dt/4) ' &
                    // 'or raise the stiffness')
            else
                call raise(err, err_input, trim(m) // '; move them apart or raise ' &
                    // 'initial_overlap')
            end if
        end if
    end subroutine sim_forces

    !> Largest distance from the rotation axis (through c along omega) of the corners of
    !! the box [lo, hi] [m]: bounds how far a wall point near any particle moves per radian.
    pure function axis_lever(c, omega, lo, hi) result(d)
        real(dp), intent(in) :: c(3), omega(3), lo(3), hi(3)
        real(dp) :: d, a(3), x(3), r(3)
        integer :: k
        a = omega / norm2(omega)
        d = 0.0_dp
        do k = 0, 7
            x = merge(hi, lo, [btest(k, 0), btest(k, 1), btest(k, 2)])
            r = x - c
            r = r - dot_product(r, a) * a
            d = max(d, norm2(r))
        end do
    end function axis_lever

    !> The middle of a step, after the first half kick and drift (dmax2: the largest
    !! squared displacement since the last rebuild [m^2]): walls move, the candidates are
    !! rebuilt if a particle or wall may have crossed the skin, forces at the new positions.
    subroutine step_forces(sim, dmax2, err)
        type(sim_type), intent(inout) :: sim
        real(dp), intent(in) :: dmax2
        type(error_type), intent(inout) :: err
        real(dp) :: dmax, lever, lo(3), hi(3)
        integer :: w
        logical :: need
        character(len=40) :: when
        dmax = sqrt(dmax2)
        need = 2.0_dp * dmax > sim%skin
        if (sim%nwall > 0) then
            lo = sim%box_lo
            hi = sim%box_hi
            do w = 1, sim%nwall
                if (any(sim%walls(w)%omega /= 0.0_dp)) then
                    lever = axis_lever(sim%walls(w)%center, sim%walls(w)%omega, lo, hi) &
                        + sim%skin
                else
                    lever = 0.0_dp
                end if
                call wall_move(sim%walls(w), sim%dt, lever)
                need = need .or. (dmax + sim%walls(w)%disp > sim%skin)
            end do
        end if
        if (need) then
            call sim_rebuild(sim, err)
            if (err%code /= 0) return
        end if
        write(when, '(a,i0)') 'at step ', sim%step + 1
        call sim_forces(sim, .true., sim%max_overlap, trim(when), err, zeroed=.true.)
    end subroutine step_forces

    !> The end of a step: the second half kick (with fuse, together with the next step's
    !! first half kick and drift, which then sets the next step's dmax2 [m^2]), the step
    !! counted, the divergence and energy guards. When a guard stops a fused step, the
    !! particles have already had the next step's first half kick and drift; the run is
    !! lost either way.
    subroutine step_close(sim, fuse, dmax2, err)
        type(sim_type), intent(inout) :: sim
        logical, intent(in) :: fuse
        real(dp), intent(inout) :: dmax2
        type(error_type), intent(inout) :: err
        real(dp) :: wfixed, lever, ke, re, pe, budget, flow
        integer :: bad, k
        character(len=400) :: m
        call second_half_kick(sim%p, sim%bf, sim%dt, sim%rotation, fuse, sim%threads, bad, &
            wfixed, ke, re, pe, dmax2)
        sim%acc(e_boundary) = sim%acc(e_boundary) + wfixed
        sim%step = sim%step + 1
        sim%time = sim%time + sim%dt
        if (bad > 0) then
            write(m, '(a,i0,a,es12.5,a,i0,a,a)') 'non-finite velocity at step ', sim%step, &
                ' (t = ', sim%time, ' s) for particle ', sim%p%id(bad), &
                '; the run diverged: reduce dt (try dt/4) or check the contact stiffness'
            call raise(err, err_unstable, m)
            return
        end if
        ! energy guard: elastic energy and dissipation are >= 0, so the kinetic energy can
        ! never exceed what came in: budget = reference + work of walls and the user -
        ! potential. A stable run can overshoot it only by its integration error, a small
        ! fraction of the energy that has flowed (the energy at the start above its
        ! potential, the potential released, the work done, the energy dissipated); the
        ! guard allows a quarter of that flow, plus a floor, and catches a divergence
        ! (energy grows by factors) within a few steps.
        if (sim%energy_guard .and. sim%ledger_set) then
            budget = sim%acc(e_reference) + sim%acc(e_boundary) + sim%acc(e_external) - pe
            flow = abs(sim%acc(e_reference) - sim%pe0) + abs(pe - sim%pe0) &
                + abs(sim%acc(e_boundary)) + abs(sim%acc(e_external)) &
                + sim%acc(e_damping) + abs(sim%acc(e_friction))
            if (ke + re > max(budget, 0.0_dp) + 0.25_dp * flow + sim%energy_floor) then
                ! name the fastest free particle (only now: the loop costs nothing otherwise)
                bad = 0
                lever = -1.0_dp
                do k = 1, sim%p%n
                    if (sim%p%fixed(k) /= 0) cycle
                    if (sum(sim%p%vel(:, k)**2) > lever) then
                        lever = sum(sim%p%vel(:, k)**2)
                        bad = k
                    end if
                end do
                if (bad == 0) bad = 1
                write(m, '(a,i0,a,es12.5,a,es11.4,a,es11.4,a,i0,a,es11.4,a,a)') &
                    'kinetic energy grows with no work input at step ', sim%step, &
                    ' (t = ', sim%time, ' s): ', ke + re, ' J against ', max(budget, 0.0_dp), &
                    ' J available, fastest particle ', sim%p%id(bad), ' at ', &
                    sqrt(max(lever, 0.0_dp)), ' m/s; the integration is unstable: ', &
                    'reduce dt (try dt/4) or check the contact stiffness'
                call raise(err, err_unstable, m)
            end if
        end if
    end subroutine step_close

    !> Advance nsteps time steps (velocity Verlet; see hidem_integrator); stops at the
    !! first error (message says where and why). A step: first half kick and drift,
    !! step_forces, step_close. Each step's second half kick is done in the same pass over
    !! the particles as the next step's first (the last step's alone, so the velocities
    !! are at a whole step when it returns): the same numbers, bit for bit, as nsteps
    !! calls with nsteps = 1.
    subroutine sim_advance(sim, nsteps, err)
        type(sim_type), intent(inout) :: sim
        integer(i8), intent(in) :: nsteps
        type(error_type), intent(inout) :: err
        integer(i8) :: s
        real(dp) :: dmax2
        if (nsteps < 0) then
            call raise(err, err_input, 'the number of steps must be >= 0')
            return
        end if
        call sim_prepare(sim, err)
        if (err%code /= 0) return
        if (nsteps == 0) return   ! the first half kick belongs to a step
        call first_half_kick(sim%p, sim%bf, sim%dt, sim%rotation, sim%threads, dmax2)
        do s = 1, nsteps
            call step_forces(sim, dmax2, err)
            if (err%code /= 0) return
            call step_close(sim, s < nsteps, dmax2, err)
            if (err%code /= 0) return
        end do
    end subroutine sim_advance

    !> Mechanical energy now: kinetic + rotational + elastic + potential [J].
    function sim_energy_now(sim) result(e)
        type(sim_type), intent(in) :: sim
        real(dp) :: e, ee(n_energies)
        call sim_energies(sim, ee)
        e = ee(e_kinetic) + ee(e_rotational) + ee(e_elastic) + ee(e_potential)
    end function sim_energy_now

    !> The energy ledger [J] (indices e_*): kinetic and rotational energy of the free
    !! particles, elastic energy in the contacts, potential of the body forces, energy
    !! dissipated by the dashpots and by sliding/rolling, work done by moving walls and
    !! prescribed particles, energy put in by the user between chunks, the reference
    !! energy at the start, and the closure error
    !!   (kinetic + rotational + elastic + potential)
    !!      - (reference + boundary + external - damping - friction).
    subroutine sim_energies(sim, e)
        type(sim_type), intent(in) :: sim
        real(dp), intent(out) :: e(n_energies)
        integer :: i, r
        integer(i4) :: dummy(1)
        e = 0.0_dp
        do i = 1, sim%p%n
            if (sim%p%fixed(i) /= 0) cycle
            e(e_kinetic) = e(e_kinetic) + 0.5_dp * sim%p%mass(i) * sum(sim%p%vel(:, i)**2)
            e(e_rotational) = e(e_rotational) + 0.5_dp * sim%p%inertia(i) * sum(sim%p%omega(:, i)**2)
        end do
        e(e_potential) = potential_energy(sim%bf, sim%p)
        if (sim%cards_valid .and. sim%prepared .and. sim%p%n > 0) then
            e(e_elastic) = buffer_elastic_energy(sim%model, sim%pairs, sim%nmat, sim%pool, &
                sim%heads, sim%walls, sim%p%n, .true., dummy, sim%p%pos, sim%p%radius, &
                sim%p%mat)
        end if
        e(e_damping) = sim%acc(e_damping)
        e(e_friction) = sim%acc(e_friction)
        e(e_boundary) = sim%acc(e_boundary)
        e(e_external) = sim%acc(e_external)
        e(e_reference) = sim%acc(e_reference)
        e(e_closure) = e(e_kinetic) + e(e_rotational) + e(e_elastic) + e(e_potential) &
            - (e(e_reference) + e(e_boundary) + e(e_external) - e(e_damping) - e(e_friction))
    end subroutine sim_energies

    !> Memory held [bytes]: 1 particle attributes, 2 card pool, 3 chain heads,
    !! 4 division lists and working buffer, 5 largest transient cells so far,
    !! 6 bytes per card, 7 cards in use.
    subroutine sim_memory(sim, b)
        type(sim_type), intent(in) :: sim
        integer(i8), intent(out) :: b(7)
        b = 0
        b(1) = particles_bytes(sim%p)
        b(2) = pool_bytes(sim%pool)
        if (allocated(sim%heads)) b(3) = 8_i8 * size(sim%heads)
        b(4) = division_bytes(sim%div)
        if (allocated(sim%buf%gidx)) b(4) = b(4) + buffer_bytes(size(sim%buf%gidx))
        b(5) = sim%cells_peak
        b(6) = card_bytes(sim%pool)
        b(7) = sim%pool%nused
    end subroutine sim_memory

    !> Number of cards (candidate pairs, particle-particle and particle-wall).
    function sim_card_count(sim) result(m)
        type(sim_type), intent(in) :: sim
        integer :: m
        m = int(sim%pool%nused)
    end function sim_card_count

    !> Every card: ij(1) the owner particle, ij(2) the partner (1-based user indices; a
    !! wall as -w),
    !! and hist(1:6) its history (tangential spring, rolling spring; zeros where unused).
    subroutine sim_cards(sim, m, ij, hist)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: m
        integer(i4), intent(out) :: ij(2, m)
        real(dp), intent(out) :: hist(6, m)
        type(card_type), pointer :: c
        integer :: i, k, b, kk, mask
        k = 0
        ij = 0
        hist = 0.0_dp
        mask = ishft(1, sim%pool%shift) - 1
        do i = 1, sim%p%n
            c => sim%heads(i)%p
            do while (associated(c))
                k = k + 1
                if (k > m) return
                ij(1, k) = sim%p%uidx(i)
                ij(2, k) = c%j
                if (c%j > 0) ij(2, k) = sim%p%uidx(c%j)
                if (sim%pool%nhist > 0) then
                    b = ishft(c%slot - 1, -sim%pool%shift) + 1
                    kk = iand(c%slot - 1, mask) + 1
                    hist(1:sim%pool%nhist, k) = sim%pool%blocks(b)%hist(1:sim%pool%nhist, kk)
                end if
                ! reported from the side of the lower user index (the history of j on i
                ! is minus that of i on j)
                if (ij(2, k) > 0 .and. ij(2, k) < ij(1, k)) then
                    ij(:, k) = [ij(2, k), ij(1, k)]
                    hist(:, k) = -hist(:, k)
                end if
                c => c%next
            end do
        end do
    end subroutine sim_cards

    !> The touching contacts now (at most m): ij as in sim_cards (the lower user index
    !! first), force(3) on the first particle [N] and the contact point cp(3) [m]; mc
    !! returns the count found.
    subroutine sim_contacts(sim, m, ij, force, cp, mc)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: m
        integer(i4), intent(out) :: ij(2, m)
        real(dp), intent(out) :: force(3, m), cp(3, m)
        integer, intent(out) :: mc
        type(card_type), pointer :: c
        integer :: i, j, b, kk, mask
        real(dp) :: d(3), dist, delta, nrm(3), ai, aj, vrel(3), wrel(3), fn, ft(3), mr(3)
        real(dp) :: ed, ef, h(6), x(3), uw(3)
        logical :: hit
        mc = 0
        ij = 0
        force = 0.0_dp
        cp = 0.0_dp
        if (.not. (sim%prepared .and. sim%cards_valid)) return
        mask = ishft(1, sim%pool%shift) - 1
        do i = 1, sim%p%n
            c => sim%heads(i)%p
            do while (associated(c))
                h = 0.0_dp
                if (sim%pool%nhist > 0) then
                    b = ishft(c%slot - 1, -sim%pool%shift) + 1
                    kk = iand(c%slot - 1, mask) + 1
                    h(1:sim%pool%nhist) = sim%pool%blocks(b)%hist(1:sim%pool%nhist, kk)
                end if
                if (c%j > 0) then
                    j = c%j
                    d = sim%p%pos(:, i) - sim%p%pos(:, j)
                    dist = norm2(d)
                    delta = sim%p%radius(i) + sim%p%radius(j) - dist
                    if (delta > 0.0_dp .and. dist > 0.0_dp) then
                        nrm = d / dist
                        ai = sim%p%radius(i) - 0.5_dp * delta
                        aj = sim%p%radius(j) - 0.5_dp * delta
                        vrel = sim%p%vel(:, i) - sim%p%vel(:, j) &
                            - cross(ai * sim%p%omega(:, i) + aj * sim%p%omega(:, j), nrm)
                        wrel = sim%p%omega(:, i) - sim%p%omega(:, j)
                        call contact_force(sim%model, sim%pairs(sim%p%mat(j), sim%p%mat(i)), &
                            delta, nrm, vrel, wrel, &
                            sim%p%radius(i) * sim%p%radius(j) / (sim%p%radius(i) + sim%p%radius(j)), &
                            sim%p%mass(i) * sim%p%mass(j) / (sim%p%mass(i) + sim%p%mass(j)), &
                            sim%dt, .false., h, fn, ft, mr, ed, ef)
                        mc = mc + 1
                        if (mc <= m) then
                            ij(:, mc) = [sim%p%uidx(i), sim%p%uidx(j)]
                            force(:, mc) = fn * nrm + ft
                            cp(:, mc) = sim%p%pos(:, i) - ai * nrm
                            if (ij(2, mc) < ij(1, mc)) then
                                ij(:, mc) = [ij(2, mc), ij(1, mc)]
                                force(:, mc) = -force(:, mc)
                            end if
                        end if
                    end if
                else
                    x = sim%p%pos(:, i)
                    call wall_contact(sim%walls(-c%j), x, sim%p%radius(i), hit, delta, nrm, d)
                    if (hit .and. delta > 0.0_dp) then
                        uw = wall_velocity_at(sim%walls(-c%j), d)
                        ai = sim%p%radius(i) - delta
                        vrel = sim%p%vel(:, i) - uw - ai * cross(sim%p%omega(:, i), nrm)
                        wrel = sim%p%omega(:, i) - sim%walls(-c%j)%omega
                        call contact_force(sim%model, sim%pairs(sim%walls(-c%j)%mat, sim%p%mat(i)), &
                            delta, nrm, vrel, wrel, sim%p%radius(i), sim%p%mass(i), sim%dt, &
                            .false., h, fn, ft, mr, ed, ef)
                        mc = mc + 1
                        if (mc <= m) then
                            ij(:, mc) = [sim%p%uidx(i), c%j]
                            force(:, mc) = fn * nrm + ft
                            cp(:, mc) = d
                        end if
                    end if
                end if
                c => c%next
            end do
        end do
    end subroutine sim_contacts

    !> Largest overlap among the given spheres and between them and the walls, as a
    !! fraction of the smaller radius: worst, with the pair (wi, wj) (1-based; a wall as
    !! -w; 0 0 when nothing touches). Uses transient cells; the simulation is unchanged.
    subroutine sim_check_overlaps(sim, n, pos, radius, worst, wi, wj, err)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: n
        real(dp), intent(in) :: pos(3, n), radius(n)
        real(dp), intent(out) :: worst
        integer, intent(out) :: wi, wj
        type(error_type), intent(inout) :: err
        type(cells_type) :: cells
        integer :: i, k, w, ncand, stat
        integer(i4) :: dummy(1)
        integer(i4), allocatable :: cand(:), candl(:)
        real(dp) :: ratio, gap
        worst = 0.0_dp
        wi = 0
        wj = 0
        if (n == 0) return
        call cells_build(cells, n, pos, radius, 0.0_dp, stat)
        if (stat /= 0) then
            call raise(err, err_memory, 'cannot allocate cells for the overlap check')
            return
        end if
        allocate(cand(64), candl(64))
        do i = 1, n
            ncand = 0
            call cells_candidates(cells, i, pos, radius, 0.0_dp, dummy, .true., ncand, cand, candl)
            do k = 1, ncand
                ratio = (radius(i) + radius(cand(k)) - norm2(pos(:, i) - pos(:, cand(k)))) &
                    / min(radius(i), radius(cand(k)))
                if (ratio > worst) then
                    worst = ratio
                    wi = i
                    wj = cand(k)
                end if
            end do
            do w = 1, sim%nwall
                gap = wall_gap(sim%walls(w), pos(:, i), radius(i))
                if (gap < 0.0_dp .and. -gap / radius(i) > worst) then
                    worst = -gap / radius(i)
                    wi = i
                    wj = -w
                end if
            end do
        end do
        call cells_free(cells)
    end subroutine sim_check_overlaps

    !> Pack the scalar settings and counters (the checkpoint header; docs/formats.md).
    !! iset: 1 law, 2 materials, 3 particles, 4 walls, 5 history per card, 6:8 regions,
    !! 9 step, 10 rebuilds, 11 cards added, 12 cards removed, 13 flag bits (0 check_dt,
    !! 1 ledger set, 2 rotation, 3 cards valid, 4 forces valid, 5 central gravity,
    !! 6 tangential, 7 rolling, 8 energy guard, 9:10 rotation mode + 1), 14 cards,
    !! 15 division stored, 16 step of the last spatial sort.
    !! rset: 1 time, 2 dt, 3 skin, 4 max_overlap, 5 initial_overlap, 6:8 gravity,
    !! 9:11 central centre, 12 central mu, 13:22 energy accounts, 23 potential energy
    !! at the start of the ledger, 24:29 particle bounding box at the last rebuild,
    !! 30 the dt last checked against the critical step, 31 steps between spatial sorts,
    !! 32 reserved.
    subroutine sim_settings_pack(sim, iset, rset)
        type(sim_type), intent(in) :: sim
        integer(i8), intent(out) :: iset(n_iset)
        real(dp), intent(out) :: rset(n_rset)
        integer(i8) :: f
        iset = 0
        rset = 0.0_dp
        f = 0
        if (sim%check_dt) f = ibset(f, 0)
        if (sim%ledger_set) f = ibset(f, 1)
        if (sim%rotation) f = ibset(f, 2)
        if (sim%cards_valid) f = ibset(f, 3)
        if (sim%forces_valid) f = ibset(f, 4)
        if (sim%bf%central) f = ibset(f, 5)
        if (sim%model%tangential) f = ibset(f, 6)
        if (sim%model%rolling) f = ibset(f, 7)
        if (sim%energy_guard) f = ibset(f, 8)
        f = ior(f, ishft(int(sim%rotation_mode + 1, i8), 9))
        iset(1:8) = [int(sim%model%law, i8), int(sim%nmat, i8), int(sim%p%n, i8), &
            int(sim%nwall, i8), int(sim%pool%nhist, i8), int(sim%div%nx, i8), &
            int(sim%div%ny, i8), int(sim%div%nz, i8)]
        iset(9:13) = [sim%step, sim%nrebuild, sim%cards_added, sim%cards_removed, f]
        iset(14) = sim%pool%nused
        if (sim%div%nreg > 1 .and. allocated(sim%div%members)) iset(15) = 1
        iset(16) = sim%last_sort
        rset(1:5) = [sim%time, sim%dt, sim%skin, sim%max_overlap, sim%initial_overlap]
        rset(6:8) = sim%bf%g
        rset(9:11) = sim%bf%center
        rset(12) = sim%bf%mu
        rset(13:22) = sim%acc
        rset(23) = sim%pe0
        rset(24:26) = sim%box_lo
        rset(27:29) = sim%box_hi
        rset(30) = sim%dt_checked
        rset(31) = real(sim%sort_every, dp)
    end subroutine sim_settings_pack

    !> Inverse of sim_settings_pack for a restart (the pair table is rebuilt at prepare).
    subroutine sim_settings_unpack(sim, iset, rset)
        type(sim_type), intent(inout) :: sim
        integer(i8), intent(in) :: iset(n_iset)
        real(dp), intent(in) :: rset(n_rset)
        sim%model%law = int(iset(1))
        sim%div%nx = int(iset(6))
        sim%div%ny = int(iset(7))
        sim%div%nz = int(iset(8))
        sim%div%nreg = sim%div%nx * sim%div%ny * sim%div%nz
        sim%step = iset(9)
        sim%nrebuild = iset(10)
        sim%cards_added = iset(11)
        sim%cards_removed = iset(12)
        sim%check_dt = btest(iset(13), 0)
        sim%ledger_set = btest(iset(13), 1)
        sim%rotation = btest(iset(13), 2)
        sim%cards_valid = btest(iset(13), 3)
        sim%forces_valid = btest(iset(13), 4)
        sim%bf%central = btest(iset(13), 5)
        sim%model%tangential = btest(iset(13), 6)
        sim%model%rolling = btest(iset(13), 7)
        sim%energy_guard = btest(iset(13), 8)
        sim%rotation_mode = int(iand(ishft(iset(13), -9), 3_i8)) - 1
        sim%last_sort = iset(16)
        sim%model%nhist = int(iset(5))
        sim%model%it = 1
        sim%model%ir = merge(4, 1, sim%model%tangential)
        sim%time = rset(1)
        sim%dt = rset(2)
        sim%skin = rset(3)
        sim%max_overlap = rset(4)
        sim%initial_overlap = rset(5)
        sim%bf%g = rset(6:8)
        sim%bf%center = rset(9:11)
        sim%bf%mu = rset(12)
        sim%acc = rset(13:22)
        sim%pe0 = rset(23)
        sim%box_lo = rset(24:26)
        sim%box_hi = rset(27:29)
        sim%dt_checked = rset(30)
        sim%sort_every = nint(rset(31), i8)
        sim%prepared = .false.
    end subroutine sim_settings_unpack

    !> Memory a run would need with nx * ny * nz regions [bytes]: est(1) particle
    !! attributes, 2 chain heads, 3 cards (the candidates counted now, at the history size
    !! the materials need), 4 division lists, 5 transient peak (cells of the largest
    !! buffer plus the buffer itself), 6 the total. The simulation is unchanged.
    subroutine sim_memory_estimate(sim, nx, ny, nz, est, err)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: nx, ny, nz
        integer(i8), intent(out) :: est(6)
        type(error_type), intent(inout) :: err
        type(cells_type) :: cells
        type(division_type) :: div
        integer :: i, w, ncand, stat, nh, k
        integer(i4) :: dummy(1)
        integer(i4), allocatable :: cand(:), candl(:)
        integer(i8) :: ncards
        logical :: has_t, has_r
        est = 0
        if (sim%p%n == 0) return
        has_t = .false.
        has_r = .false.
        do k = 1, sim%nmat
            has_t = has_t .or. sim%mats(k)%friction > 0.0_dp
            has_r = has_r .or. sim%mats(k)%rolling_friction > 0.0_dp
        end do
        nh = merge(3, 0, has_t) + merge(3, 0, has_r)
        ! the particles themselves (halo slots are counted with the transient part)
        est(1) = int(sim%p%n, i8) * (18_i8 * 8 + 3 * 8 + 13)
        est(2) = 8_i8 * sim%p%n
        if (sim%cards_valid) then
            ncards = sim%pool%nused
        else
            call cells_build(cells, sim%p%n, sim%p%pos, sim%p%radius, sim%skin, stat)
            if (stat /= 0) then
                call raise(err, err_memory, 'cannot allocate the cells of the estimate')
                return
            end if
            allocate(cand(64), candl(64))
            ncards = 0
            do i = 1, sim%p%n
                ncand = 0
                call cells_candidates(cells, i, sim%p%pos, sim%p%radius, sim%skin, dummy, &
                    .true., ncand, cand, candl)
                ncards = ncards + ncand
                do w = 1, sim%nwall
                    if (wall_gap(sim%walls(w), sim%p%pos(:, i), sim%p%radius(i)) < sim%skin) &
                        ncards = ncards + 1
                end do
            end do
            call cells_free(cells)
        end if
        ! the pool grows in blocks of 4096 cards
        est(3) = ((ncards + 4095) / 4096 + 1) * 4096 * (24_i8 + 8_i8 * max(nh, 1))
        if (nx * ny * nz <= 1) then
            est(5) = cells_bytes(sim%p%n) + 4_i8 * 2 * 1024
        else
            div%nx = nx
            div%ny = ny
            div%nz = nz
            call division_plan(div, sim%p%n, sim%p%pos, 2.0_dp * maxval(sim%p%radius(1:sim%p%n)) &
                + sim%skin, stat)
            if (stat /= 0) then
                call raise(err, err_memory, 'cannot plan the division for the estimate')
                return
            end if
            est(4) = division_bytes(div)
            ! rebuild scratch and cells of the largest region, the halo slots, the message
            est(5) = buffer_bytes(div%maxbuf) + cells_bytes(div%maxbuf) &
                + int(max_halo(div), i8) * (18_i8 * 8 + 3 * 8 + 13 + 56)
            call division_free(div)
        end if
        est(6) = sum(est(1:5))
    end subroutine sim_memory_estimate
end module hidem_simulation
