!> Binary files of the standalone program: the particle file it reads and the snapshots
!! it writes (format in docs/formats.md). Stream access, native byte order (little-endian
!! on every machine hidem targets), no record markers.
module hidem_program_io
    use hidem_kinds, only: dp, i4, i8
    use hidem_errors, only: error_type, raise, err_io, err_input
    use hidem_simulation, only: sim_type, sim_energies, n_energies
    use, intrinsic :: iso_c_binding, only: c_char, c_int, c_null_char
    use hidem_checkpoint, only: checkpoint_write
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

    public :: read_particle_file, write_snapshot, particle_magic, snapshot_magic
    public :: write_checkpoint_atomic

    character(len=8), parameter :: particle_magic = 'HIDEMP01'
    character(len=8), parameter :: snapshot_magic = 'HIDEMS01'

contains

    !> Read a particle file: magic, n (int32), pos(3,n), vel(3,n), omega(3,n), radius(n)
    !! (float64), material(n) (int32, 0-based), fixed(n) (int32), id(n) (int32).
    subroutine read_particle_file(path, n, pos, vel, omega, radius, mat, fixed, id, err)
        character(len=*), intent(in) :: path
        integer, intent(out) :: n
        real(dp), allocatable, intent(out) :: pos(:, :), vel(:, :), omega(:, :), radius(:)
        integer(i4), allocatable, intent(out) :: mat(:), fixed(:), id(:)
        type(error_type), intent(inout) :: err
        integer :: u, ios
        character(len=8) :: magic
        integer(i4) :: n4
        n = 0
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
        allocate(pos(3, n), vel(3, n), omega(3, n), radius(n), mat(n), fixed(n), id(n))
        read(u, iostat=ios) pos, vel, omega, radius, mat, fixed, id
        close(u)
        if (ios /= 0) then
            call raise(err, err_io, trim(path) // ' is truncated')
            return
        end if
        mat = mat + 1
    end subroutine read_particle_file

    !> Write a snapshot: magic, version (int32 = 1), step (int64), time (float64),
    !! n (int32), nwall (int32), pos, vel, omega (3,n float64), radius (n float64),
    !! id (n int32), energies (10 float64), then per wall: angle (float64), translation
    !! (3 float64), force (3 float64). Written to path.tmp then renamed.
    subroutine write_snapshot(sim, path, err)
        type(sim_type), intent(in) :: sim
        character(len=*), intent(in) :: path
        type(error_type), intent(inout) :: err
        integer :: u, ios, w, n
        real(dp) :: e(n_energies)
        real(dp), allocatable :: v3(:, :), s1(:)
        integer(i4), allocatable :: i1(:)
        call sim_energies(sim, e)
        open(newunit=u, file=trim(path) // '.tmp', access='stream', form='unformatted', &
            status='replace', action='write', iostat=ios)
        if (ios /= 0) then
            call raise(err, err_io, 'cannot write ' // trim(path))
            return
        end if
        write(u) snapshot_magic, 1_i4, int(sim%step, i8), sim%time, int(sim%p%n, i4), &
            int(sim%nwall, i4)
        ! in the order of the particle file (the core keeps its own order: p%uidx maps)
        n = sim%p%n
        allocate(v3(3, n), s1(n), i1(n))
        v3(:, sim%p%uidx(1:n)) = sim%p%pos(:, 1:n)
        write(u) v3
        v3(:, sim%p%uidx(1:n)) = sim%p%vel(:, 1:n)
        write(u) v3
        v3(:, sim%p%uidx(1:n)) = sim%p%omega(:, 1:n)
        write(u) v3
        s1(sim%p%uidx(1:n)) = sim%p%radius(1:n)
        i1(sim%p%uidx(1:n)) = sim%p%id(1:n)
        write(u) s1, i1, e
        do w = 1, sim%nwall
            write(u) sim%walls(w)%angle, sim%walls(w)%shift, sim%walls(w)%force
        end do
        close(u)
        ios = c_rename(trim(path) // '.tmp' // c_null_char, trim(path) // c_null_char)
        if (ios /= 0) call raise(err, err_io, 'cannot rename the snapshot to ' // trim(path))
    end subroutine write_snapshot

    !> Write a checkpoint atomically: to path.tmp, flushed to disk (fsync), then renamed
    !! over path, so a run killed while writing leaves the previous checkpoint intact.
    subroutine write_checkpoint_atomic(sim, path, err)
        type(sim_type), intent(in) :: sim
        character(len=*), intent(in) :: path
        type(error_type), intent(inout) :: err
        integer(c_int) :: fd, r
        call checkpoint_write(sim, trim(path) // '.tmp', err)
        if (err%code /= 0) return
        fd = c_open(trim(path) // '.tmp' // c_null_char, 0_c_int)
        if (fd >= 0) then
            r = c_fsync(fd)
            r = c_close(fd)
        end if
        r = c_rename(trim(path) // '.tmp' // c_null_char, trim(path) // c_null_char)
        if (r /= 0) call raise(err, err_io, 'cannot rename the checkpoint to ' // trim(path))
    end subroutine write_checkpoint_atomic
end module hidem_program_io
