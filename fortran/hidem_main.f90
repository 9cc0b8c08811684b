!> hidem-run: the standalone program. Reads a namelist input and a particle file, runs
!! the same engine as the Python layer, writes snapshots and a final state.
!!
!! Usage: hidem-run input.nml
!! The input holds one &run group, then nmaterials &material groups, then nwalls &wall
!! groups (docs/formats.md). Exit status 0 on success, 1 on any error (message on stderr).
program hidem_main
    use, intrinsic :: iso_fortran_env, only: error_unit, output_unit
    use hidem_kinds, only: dp, i4, i8
    use hidem_errors, only: error_type
    use hidem_materials, only: law_linear, law_hertz
    use hidem_simulation, only: sim_type, hidem_malloc_policy, sim_set_materials, sim_set_law, &
        sim_add_wall, sim_set_wall_motion, sim_prepare, sim_advance, sim_set_regions, &
        sim_energies, n_energies, e_closure
    use hidem_program_io, only: load_particle_file, write_snapshot, write_checkpoint_atomic
    use hidem_checkpoint, only: checkpoint_read
    implicit none

    integer, parameter :: maxv = 64
    type(sim_type) :: sim
    type(error_type) :: err
    character(len=1024) :: input, msg
    integer :: u, ios, k, n, iw, nv_
    integer(i8) :: s, chunk
    real(dp), allocatable :: props(:, :)
    real(dp) :: e(n_energies)
    character(len=16) :: kind_name

    ! &run
    real(dp) :: dt = 0.0_dp, skin = 0.0_dp, gravity(3) = 0.0_dp, central_center(3) = 0.0_dp
    real(dp) :: central_mu = 0.0_dp, max_overlap = 0.5_dp, initial_overlap = 0.01_dp
    integer(i8) :: nsteps = 0, output_every = 0, checkpoint_every = 0
    integer :: nmaterials = 1, nwalls = 0, regions(3) = 1, threads = 1
    logical :: central = .false., check_dt = .true.
    character(len=16) :: law = 'hertz'
    character(len=512) :: particle_file = 'particles.bin', output_prefix = 'snap'
    character(len=512) :: checkpoint_file = 'checkpoint.bin', restart_file = ''
    namelist /run/ dt, nsteps, output_every, skin, law, gravity, central, central_center, &
        central_mu, regions, max_overlap, initial_overlap, check_dt, nmaterials, nwalls, &
        particle_file, output_prefix, checkpoint_every, checkpoint_file, restart_file, threads
    ! &material
    real(dp) :: young, poisson, density, restitution, friction, rolling_friction, kn, kt_ratio
    namelist /material/ young, poisson, density, restitution, friction, rolling_friction, kn, &
        kt_ratio
    ! &wall
    character(len=16) :: kind
    real(dp) :: point(3), normal(3), wall_radius, half_length, vertices(3, maxv)
    real(dp) :: velocity(3), angular_velocity(3), center(3)
    integer :: nv, wall_material
    logical :: inside
    namelist /wall/ kind, point, normal, wall_radius, half_length, inside, nv, vertices, &
        wall_material, velocity, angular_velocity, center

    call hidem_malloc_policy()
    if (command_argument_count() < 1) then
        write(error_unit, '(a)') 'usage: hidem-run input.nml'
        stop 1
    end if
    call get_command_argument(1, input)
    open(newunit=u, file=trim(input), status='old', action='read', iostat=ios)
    if (ios /= 0) call die('cannot open ' // trim(input))
    read(u, nml=run, iostat=ios, iomsg=msg)
    if (ios /= 0) call die('reading &run: ' // trim(msg))
    if (len_trim(restart_file) > 0) then
        ! a restart: the checkpoint holds the whole state; &run gives steps and output
        close(u)
        call checkpoint_read(sim, trim(restart_file), err)
        call check()
        sim%threads = max(1, threads)
        call sim_prepare(sim, err)
        call check()
        call time_loop()
        stop
    end if

    allocate(props(8, nmaterials))
    do k = 1, nmaterials
        young = 1.0e7_dp; poisson = 0.25_dp; density = 2500.0_dp; restitution = 0.5_dp
        friction = 0.5_dp; rolling_friction = 0.0_dp; kn = 1.0e4_dp; kt_ratio = 2.0_dp / 7.0_dp
        read(u, nml=material, iostat=ios, iomsg=msg)
        if (ios /= 0) call die('reading &material: ' // trim(msg))
        props(:, k) = [young, poisson, density, restitution, friction, rolling_friction, kn, &
            kt_ratio]
    end do
    call sim_set_materials(sim, nmaterials, props, err)
    call check()
    select case (trim(law))
    case ('linear')
        call sim_set_law(sim, law_linear, err)
    case ('hertz')
        call sim_set_law(sim, law_hertz, err)
    case default
        call die('law = "' // trim(law) // '" is unknown: use "linear" or "hertz"')
    end select
    call check()

    call load_particle_file(sim, trim(particle_file), err)
    call check()

    do k = 1, nwalls
        kind = 'plane'; point = 0; normal = [0.0_dp, 0.0_dp, 1.0_dp]; wall_radius = 0
        half_length = 0; inside = .true.; nv = 0; vertices = 0; wall_material = -1
        velocity = 0; angular_velocity = 0; center = 0
        read(u, nml=wall, iostat=ios, iomsg=msg)
        if (ios /= 0) call die('reading &wall: ' // trim(msg))
        kind_name = kind
        nv_ = max(nv, 1)
        select case (trim(kind_name))
        case ('plane')
            call sim_add_wall(sim, 1, point, normal, 0.0_dp, 0.0_dp, 0, 0, vertices, &
                wall_material + 1, iw, err)
        case ('polygon')
            call sim_add_wall(sim, 2, point, normal, 0.0_dp, 0.0_dp, 0, nv, vertices, &
                wall_material + 1, iw, err)
        case ('cylinder')
            call sim_add_wall(sim, 3, point, normal, wall_radius, half_length, &
                merge(1, 0, inside), 0, vertices, wall_material + 1, iw, err)
        case ('sphere')
            call sim_add_wall(sim, 4, point, normal, wall_radius, 0.0_dp, &
                merge(1, 0, inside), 0, vertices, wall_material + 1, iw, err)
        case default
            call die('wall kind = "' // trim(kind_name) // '" is unknown: plane, polygon, ' &
                // 'cylinder, sphere')
        end select
        call check()
        call sim_set_wall_motion(sim, iw, velocity, angular_velocity, center, err)
        call check()
    end do
    close(u)

    sim%dt = dt
    sim%skin = skin
    sim%bf%g = gravity
    sim%bf%central = central
    sim%bf%center = central_center
    sim%bf%mu = central_mu
    sim%max_overlap = max_overlap
    sim%initial_overlap = initial_overlap
    sim%check_dt = check_dt
    call sim_set_regions(sim, regions(1), regions(2), regions(3), err)
    call check()
    sim%threads = max(1, threads)
    call sim_prepare(sim, err)
    call check()
    if (output_every > 0) call snapshot()
    call time_loop()

contains

    !> nsteps steps with snapshots and checkpoints at their intervals (counted in
    !! absolute steps, so a restarted run writes them at the same steps), then the final
    !! state. The steps between two outputs are sim_advance calls of about a quarter of
    !! the progress interval each (one pass over the particles per step, as in a Python
    !! run; the results do not depend on how a run is cut into calls). A progress line
    !! goes to stderr every HIDEM_PROGRESS seconds (environment; default 10, 0 = none).
    subroutine time_loop()
        integer(i8) :: clock0, clock, rate, pchunk
        real(dp) :: every, elapsed, last
        every = progress_interval()
        call system_clock(clock0, rate)
        last = 0.0_dp
        pchunk = 16
        s = 0
        do while (s < nsteps)
            chunk = nsteps - s
            if (output_every > 0) chunk = min(chunk, output_every - mod(sim%step, output_every))
            if (checkpoint_every > 0) &
                chunk = min(chunk, checkpoint_every - mod(sim%step, checkpoint_every))
            if (every > 0.0_dp) chunk = min(chunk, pchunk)
            call sim_advance(sim, chunk, err)
            call check()
            s = s + chunk
            if (every > 0.0_dp) then
                call system_clock(clock)
                elapsed = real(clock - clock0, dp) / real(rate, dp)
                ! the next calls: about every / 4 seconds of steps at the speed so far
                if (elapsed > 0.0_dp) pchunk = max(1_i8, int(0.25_dp * every * &
                    real(s, dp) / elapsed, i8))
                if (elapsed - last >= every .and. s < nsteps) then
                    last = elapsed
                    write(error_unit, '(a,i0,a,i0,a,f5.1,a,es11.4,a,es9.2,a,i0,a)') &
                        'hidem-run: step ', sim%step, ' (', s, ' of this run, ', &
                        100.0_dp * real(s, dp) / real(nsteps, dp), ' %), t = ', sim%time, &
                        ' s, Cundall number ', real(sim%p%n, dp) * real(s, dp) / elapsed, &
                        ', ETA ', nint(elapsed * real(nsteps - s, dp) / real(s, dp), i8), ' s'
                    flush(error_unit)
                end if
            end if
            if (output_every > 0) then
                if (mod(sim%step, output_every) == 0) call snapshot()
            end if
            if (checkpoint_every > 0) then
                if (mod(sim%step, checkpoint_every) == 0) then
                    call write_checkpoint_atomic(sim, trim(checkpoint_file), err)
                    call check()
                end if
            end if
        end do
        call write_snapshot(sim, trim(output_prefix) // '_final.bin', err)
        call check()
        call sim_energies(sim, e)
        write(output_unit, '(a,i0,a,es14.6,a,es12.4,a)') 'hidem-run: done, step ', sim%step, &
            ', t = ', sim%time, ' s, energy closure ', e(e_closure), ' J'
    end subroutine time_loop

    !> Seconds between progress lines: HIDEM_PROGRESS from the environment, default 10.
    real(dp) function progress_interval() result(every)
        character(len=64) :: text
        integer :: length, status, ios_
        every = 10.0_dp
        call get_environment_variable('HIDEM_PROGRESS', text, length, status)
        if (status /= 0 .or. length == 0) return
        read(text, *, iostat=ios_) every
        if (ios_ /= 0 .or. .not. (every >= 0.0_dp)) &
            call die('HIDEM_PROGRESS = "' // trim(text) // '" must be a number of seconds >= 0')
    end function progress_interval

    subroutine snapshot()
        character(len=40) :: tag
        write(tag, '(a,i10.10,a)') '_', sim%step, '.bin'
        call write_snapshot(sim, trim(output_prefix) // trim(tag), err)
        call check()
    end subroutine snapshot

    subroutine check()
        if (err%code /= 0) call die(trim(err%msg))
    end subroutine check

    subroutine die(text)
        character(len=*), intent(in) :: text
        write(error_unit, '(a)') 'hidem-run: error: ' // text
        stop 1
    end subroutine die
end program hidem_main
