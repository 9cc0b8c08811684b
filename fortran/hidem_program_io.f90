!> Binary files of the standalone program: the particle file it reads and the snapshots
!! it writes (format in docs/formats.md). Stream access, native byte order (little-endian
!! on every machine hidem targets), no record markers.
module hidem_program_io
    use hidem_kinds, only: dp, i4, i8
    use hidem_errors, only: error_type, raise, err_io, err_input
    use hidem_simulation, only: sim_type, sim_energies, n_energies, sim_begin_particles, &
        sim_put_particles, sim_end_particles
    use, intrinsic :: iso_c_binding, only: c_char, c_int, c_null_char
    use hidem_checkpoint, only: checkpoint_write
    use hidem_files, only: files_clear_errno, files_close_checked
    use hidem_periodic, only: periodic_view
    implicit none
    private

    interface
        function c_rename(old, new) bind(c, name='rename') result(r)
            import :: c_char, c_int
            character(kind=c_char), intent(in) :: old(*), new(*)
            integer(c_int) :: r
        end function c_rename
        function c_open(path, flags) bind(c, name='open') result(fd)
            import :: c_char, c_int
            character(kind=c_char), intent(in) :: path(*)
            integer(c_int), value :: flags
            integer(c_int) :: fd
        end function c_open
        function c_fsync(fd) bind(c, name='fsync') result(r)
            import :: c_int
            integer(c_int), value :: fd
            integer(c_int) :: r
        end function c_fsync
        function c_close(fd) bind(c, name='close') result(r)
            import :: c_int
            integer(c_int), value :: fd
            integer(c_int) :: r
        end function c_close
    end interface

    public :: load_particle_file, write_snapshot, particle_magic, snapshot_magic
    public :: write_checkpoint_atomic

    !> Particles read or written per piece: the program's file buffers stay this small
    !! (92 bytes a particle), whatever the particle count.
    integer, parameter :: piece = 65536

    character(len=8), parameter :: particle_magic = 'HIDEMP01'
    character(len=8), parameter :: snapshot_magic = 'HIDEMS01'

contains

    !> Read a particle file into sim: magic, n (int32), pos(3,n), vel(3,n), omega(3,n),
    !! radius(n) (float64), material(n) (int32, 0-based), fixed(n) (int32), id(n) (int32).
    !! Read piece by piece straight into the core's arrays (positioned stream reads), so
    !! the file never needs a second copy of the particles in memory.
    subroutine load_particle_file(sim, path, err)
        type(sim_type), intent(inout) :: sim
        character(len=*), intent(in) :: path
        type(error_type), intent(inout) :: err
        integer :: u, ios, n, a, m
        character(len=8) :: magic
        integer(i4) :: n4
        integer(i8) :: base, nn, k, fsize
        character(len=160) :: line
        real(dp), allocatable :: pos(:, :), vel(:, :), omega(:, :), radius(:)
        integer(i4), allocatable :: mat(:), fixed(:), id(:)
        open(newunit=u, file=path, access='stream', form='unformatted', status='old', &
            action='read', iostat=ios)
        if (ios /= 0) then
            call raise(err, err_io, 'cannot open the particle file ' // trim(path))
            return
        end if
        read(u, iostat=ios) magic, n4
        if (ios /= 0 .or. magic /= particle_magic) then
            call raise(err, err_io, trim(path) // ' is not a hidem particle file (magic ' &
                // particle_magic // ')')
            close(u)
            return
        end if
        if (n4 < 0) then
            call raise(err, err_input, trim(path) // ': negative particle count')
            close(u)
            return
        end if
        n = n4
        ! the size the header promises, checked before anything is allocated for it
        inquire(unit=u, size=fsize)
        if (fsize < 12_i8 + 92_i8 * n) then
            write(line, '(a,i0,a,i0,a,i0,a)') ': the header says ', n, ' particles (', &
                12_i8 + 92_i8 * n, ' bytes) but the file has ', fsize, ' bytes'
            call raise(err, err_io, trim(path) // ' is truncated' // trim(line))
            close(u)
            return
        end if
        call sim_begin_particles(sim, n, n, err)
        if (err%code /= 0) then
            close(u)
            return
        end if
        allocate(pos(3, piece), vel(3, piece), omega(3, piece), radius(piece), mat(piece), &
            fixed(piece), id(piece))
        base = 13                 ! first byte after the magic and the count
        nn = n
        do a = 1, n, piece
            m = min(piece, n - a + 1)
            k = a - 1
            read(u, pos=base + 24 * k, iostat=ios) pos(:, 1:m)
            if (ios == 0) read(u, pos=base + 24 * nn + 24 * k, iostat=ios) vel(:, 1:m)
            if (ios == 0) read(u, pos=base + 48 * nn + 24 * k, iostat=ios) omega(:, 1:m)
            if (ios == 0) read(u, pos=base + 72 * nn + 8 * k, iostat=ios) radius(1:m)
            if (ios == 0) read(u, pos=base + 80 * nn + 4 * k, iostat=ios) mat(1:m)
            if (ios == 0) read(u, pos=base + 84 * nn + 4 * k, iostat=ios) fixed(1:m)
            if (ios == 0) read(u, pos=base + 88 * nn + 4 * k, iostat=ios) id(1:m)
            if (ios /= 0) then
                call raise(err, err_io, trim(path) // ' is truncated')
                exit
            end if
            mat(1:m) = mat(1:m) + 1
            call sim_put_particles(sim, a, m, pos(:, 1:m), vel(:, 1:m), omega(:, 1:m), &
                radius(1:m), mat(1:m), fixed(1:m), id(1:m), err)
            if (err%code /= 0) exit
        end do
        close(u)
        if (err%code == 0) call sim_end_particles(sim)
    end subroutine load_particle_file

    !> Write a snapshot: magic, version (int32 = 2), step (int64), time (float64),
    !! n (int32), nwall (int32), pos, vel, omega (3,n float64), radius (n float64),
    !! id (n int32), energies (n_energies = 14 float64; version 1 had 10), then per wall: angle (float64), translation
    !! (3 float64), force (3 float64). Written to path.tmp then renamed.
    subroutine write_snapshot(sim, path, err)
        type(sim_type), intent(in) :: sim
        character(len=*), intent(in) :: path
        type(error_type), intent(inout) :: err
        integer :: u, ios, w, n, a, m, i
        character(len=512) :: msg
        real(dp) :: e(n_energies)
        real(dp), allocatable :: v3(:, :), s1(:)
        integer(i4), allocatable :: i1(:), inv(:)
        call sim_energies(sim, e)
        msg = ''
        call files_clear_errno()
        open(newunit=u, file=trim(path) // '.tmp', access='stream', form='unformatted', &
            status='replace', action='write', iostat=ios, iomsg=msg)
        if (ios /= 0) then
            call raise(err, err_io, 'cannot write the snapshot ' // trim(path) // ': ' &
                // trim(msg))
            return
        end if
        write(u, iostat=ios, iomsg=msg) snapshot_magic, 2_i4, int(sim%step, i8), sim%time, &
            int(sim%p%n, i4), int(sim%nwall, i4)
        ! in the order of the particle file (the core keeps its own order: p%uidx maps),
        ! piece by piece through the inverse map: 4 bytes a particle, not a copy of a field
        n = sim%p%n
        allocate(inv(max(n, 1)), v3(3, piece), s1(piece), i1(piece))
        do i = 1, n
            inv(sim%p%uidx(i)) = i
        end do
        call put3(sim%p%pos, 1)
        call put3(sim%p%vel, 2)
        call put3(sim%p%omega, 0)
        do a = 1, n, piece
            m = min(piece, n - a + 1)
            do i = 1, m
                s1(i) = sim%p%radius(inv(a + i - 1))
            end do
            if (ios == 0) write(u, iostat=ios, iomsg=msg) s1(1:m)
        end do
        do a = 1, n, piece
            m = min(piece, n - a + 1)
            do i = 1, m
                i1(i) = sim%p%id(inv(a + i - 1))
            end do
            if (ios == 0) write(u, iostat=ios, iomsg=msg) i1(1:m)
        end do
        ! the whole ledger (snapshot version 2; version 1 had the first ten entries)
        if (ios == 0) write(u, iostat=ios, iomsg=msg) e
        do w = 1, sim%nwall
            if (ios == 0) write(u, iostat=ios, iomsg=msg) sim%walls(w)%angle, &
                sim%walls(w)%shift, sim%walls(w)%force
        end do
        ! the data reach the disk (fsync) before the rename makes them the snapshot
        call files_close_checked(u, trim(path) // '.tmp', ios, msg)
        if (ios == 0) call sync_file(trim(path) // '.tmp', ios, msg)
        if (ios == 0) then
            ios = c_rename(trim(path) // '.tmp' // c_null_char, trim(path) // c_null_char)
            if (ios /= 0) msg = 'cannot rename ' // trim(path) // '.tmp over it'
        end if
        if (ios /= 0) then
            call raise(err, err_io, 'cannot write the snapshot ' // trim(path) // ': ' &
                // trim(msg))
            call remove_file(trim(path) // '.tmp')
        end if
    contains
        !> Field (1 positions, 2 velocities, 0 other) in the file's order; periodic runs
        !! show positions and velocities as the next wrap leaves them (as the Python
        !! layer reads them, hidem_periodic).
        subroutine put3(x, field)
            real(dp), intent(in) :: x(:, :)
            integer, intent(in) :: field
            integer :: aa, mm, q, iw(3)
            real(dp) :: xw(3), vw(3)
            do aa = 1, n, piece
                mm = min(piece, n - aa + 1)
                do q = 1, mm
                    v3(:, q) = x(:, inv(aa + q - 1))
                end do
                if (sim%per%on .and. field > 0) then
                    do q = 1, mm
                        xw = sim%p%pos(:, inv(aa + q - 1))
                        vw = sim%p%vel(:, inv(aa + q - 1))
                        call periodic_view(sim%per, xw, vw, iw)
                        if (field == 1) v3(:, q) = xw
                        if (field == 2) v3(:, q) = vw
                    end do
                end if
                if (ios == 0) write(u, iostat=ios, iomsg=msg) v3(:, 1:mm)
            end do
        end subroutine put3
    end subroutine write_snapshot

    !> Write a checkpoint atomically: to path.tmp, flushed to disk (fsync), then renamed
    !! over path, so a run killed while writing leaves the previous checkpoint intact.
    subroutine write_checkpoint_atomic(sim, path, err)
        type(sim_type), intent(in) :: sim
        character(len=*), intent(in) :: path
        type(error_type), intent(inout) :: err
        integer :: ios
        character(len=512) :: msg
        call checkpoint_write(sim, trim(path) // '.tmp', err)
        if (err%code /= 0) then
            call remove_file(trim(path) // '.tmp')
            return
        end if
        call sync_file(trim(path) // '.tmp', ios, msg)
        if (ios == 0) then
            ios = c_rename(trim(path) // '.tmp' // c_null_char, trim(path) // c_null_char)
            if (ios /= 0) msg = 'cannot rename ' // trim(path) // '.tmp over it'
        end if
        if (ios /= 0) then
            call raise(err, err_io, 'cannot write the checkpoint ' // trim(path) // ': ' &
                // trim(msg))
            call remove_file(trim(path) // '.tmp')
        end if
    end subroutine write_checkpoint_atomic

    !> fsync the file at path (its data on the disk before a rename publishes it).
    subroutine sync_file(path, ios, msg)
        character(len=*), intent(in) :: path
        integer, intent(out) :: ios
        character(len=*), intent(inout) :: msg
        integer(c_int) :: fd, r
        ios = 0
        fd = c_open(path // c_null_char, 0_c_int)
        if (fd < 0) then
            ios = 1
            msg = 'cannot open ' // path // ' to flush it to disk'
            return
        end if
        r = c_fsync(fd)
        if (r /= 0) then
            ios = 1
            msg = 'fsync of ' // path // ' failed (the disk did not take the data)'
        end if
        r = c_close(fd)
    end subroutine sync_file

    !> Remove a file if it exists (a partial temporary file after a failed write).
    subroutine remove_file(path)
        character(len=*), intent(in) :: path
        integer :: u, ios
        open(newunit=u, file=path, status='old', iostat=ios)
        if (ios == 0) close(u, status='delete', iostat=ios)
    end subroutine remove_file
end module hidem_program_io
