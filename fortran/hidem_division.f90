!> Internal division: the domain is cut into a grid of sub-regions that are computed one
!! after another in the memory of one machine (HiDEM's serial internal division).
!!
!! At each candidate rebuild the regions are laid anew over the bounding box of the
!! particles (so they follow the occupied volume) and every particle is owned by the
!! region that holds its centre. A region's halo is every particle of another region
!! within halo = 2 rmax + skin of its box: all partners its particles can have until the
!! next rebuild. Per region and per step:
!!   buffer_gather  -- halo in: copy owned particles, then the halo, into the buffer
!!   (forces on the buffer, see hidem_forces)
!!   buffer_return  -- forces out: owned forces to the owners, and the forces of pairs
!!                     that cross the region boundary packed as an explicit message
!!                     (global index, force, torque) delivered to the halo particles'
!!                     owners.
!! Nothing but those two copies passes between regions, so a region can later live in
!! another process (MPI): gather becomes a receive, the message a send.
module hidem_division
    use hidem_kinds, only: dp, i4, i8
    use hidem_particles, only: particles_type
    implicit none
    private

    public :: division_type, buffer_type, boundary_message_type
    public :: division_plan, division_free, buffer_gather, buffer_return, division_bytes
    public :: buffer_reserve

    type :: division_type
        integer :: nx = 1, ny = 1, nz = 1
        integer :: nreg = 1
        real(dp) :: lo(3) = 0.0_dp, width(3) = 1.0_dp
        real(dp) :: halo = 0.0_dp                !< halo width [m]
        integer(i4), allocatable :: start(:)     !< (nreg+1): region r owns members(start(r)+1:start(r+1))
        integer(i4), allocatable :: members(:)   !< particle indices grouped by region
        integer(i4), allocatable :: hstart(:)    !< (nreg+1) offsets into halo_list
        integer(i4), allocatable :: halo_list(:) !< halo particles of each region
        integer :: maxbuf = 0                    !< largest owned + halo count
    end type division_type

    !> The working buffer of one region: owned particles 1..nown, then the halo.
    type :: buffer_type
        integer :: nown = 0, nb = 0
        integer(i4), allocatable :: gidx(:)
        real(dp), allocatable :: pos(:, :), vel(:, :), omega(:, :), force(:, :), torque(:, :)
        real(dp), allocatable :: radius(:), mass(:)
        integer(i4), allocatable :: mat(:)
    end type buffer_type

    !> Forces of boundary-crossing pairs, sent to the owners of the halo particles.
    type :: boundary_message_type
        integer :: n = 0
        integer(i4), allocatable :: gid(:)
        real(dp), allocatable :: f(:, :), t(:, :)
    end type boundary_message_type

contains

    !> Lay the regions over the particles and find owners and halos.
    subroutine division_plan(div, p, halo, stat)
        type(division_type), intent(inout) :: div
        type(particles_type), intent(in) :: p
        real(dp), intent(in) :: halo
        integer, intent(out) :: stat
        integer :: i, r, k, nreg, jx, jy, jz, lo3(3), hi3(3), c(3), pass
        real(dp) :: hi(3), d(3), blo(3), bhi(3)
        integer(i4), allocatable :: owner(:), cnt(:)

        stat = 0
        nreg = div%nx * div%ny * div%nz
        div%nreg = nreg
        div%halo = halo
        do k = 1, 3
            div%lo(k) = minval(p%pos(k, 1:p%n))
            hi(k) = maxval(p%pos(k, 1:p%n))
        end do
        div%width(1) = max((hi(1) - div%lo(1)) / div%nx, tiny(1.0_dp)) * (1.0_dp + 1.0e-12_dp)
        div%width(2) = max((hi(2) - div%lo(2)) / div%ny, tiny(1.0_dp)) * (1.0_dp + 1.0e-12_dp)
        div%width(3) = max((hi(3) - div%lo(3)) / div%nz, tiny(1.0_dp)) * (1.0_dp + 1.0e-12_dp)
        if (allocated(div%start)) deallocate(div%start, div%members, div%hstart, div%halo_list)
        allocate(div%start(nreg + 1), div%members(p%n), div%hstart(nreg + 1), owner(p%n), &
            cnt(nreg), stat=stat)
        if (stat /= 0) return
        cnt = 0
        do i = 1, p%n
            c = box_of(div, p%pos(:, i))
            r = region_index(div, c(1), c(2), c(3))
            owner(i) = r
            cnt(r) = cnt(r) + 1
        end do
        div%start(1) = 0
        do r = 1, nreg
            div%start(r + 1) = div%start(r) + cnt(r)
        end do
        cnt = 0
        do i = 1, p%n
            r = owner(i)
            cnt(r) = cnt(r) + 1
            div%members(div%start(r) + cnt(r)) = i
        end do
        ! halos: two passes (count, fill) over the boxes within reach of each particle
        cnt = 0
        do pass = 1, 2
            if (pass == 2) then
                div%hstart(1) = 0
                do r = 1, nreg
                    div%hstart(r + 1) = div%hstart(r) + cnt(r)
                end do
                allocate(div%halo_list(max(div%hstart(nreg + 1), 1)), stat=stat)
                if (stat /= 0) return
                cnt = 0
            end if
            do i = 1, p%n
                lo3 = box_of(div, p%pos(:, i) - halo)
                hi3 = box_of(div, p%pos(:, i) + halo)
                do jz = lo3(3), hi3(3)
                    do jy = lo3(2), hi3(2)
                        do jx = lo3(1), hi3(1)
                            r = region_index(div, jx, jy, jz)
                            if (r == owner(i)) cycle
                            blo = div%lo + div%width * [jx, jy, jz]
                            bhi = blo + div%width
                            d = max(blo - p%pos(:, i), 0.0_dp, p%pos(:, i) - bhi)
                            if (d(1)**2 + d(2)**2 + d(3)**2 >= halo * halo) cycle
                            cnt(r) = cnt(r) + 1
                            if (pass == 2) div%halo_list(div%hstart(r) + cnt(r)) = i
                        end do
                    end do
                end do
            end do
        end do
        div%maxbuf = 0
        do r = 1, nreg
            div%maxbuf = max(div%maxbuf, div%start(r + 1) - div%start(r) &
                + div%hstart(r + 1) - div%hstart(r))
        end do
    end subroutine division_plan

    pure function box_of(div, x) result(c)
        type(division_type), intent(in) :: div
        real(dp), intent(in) :: x(3)
        integer :: c(3)
        c = floor((x - div%lo) / div%width)
        c(1) = min(max(c(1), 0), div%nx - 1)
        c(2) = min(max(c(2), 0), div%ny - 1)
        c(3) = min(max(c(3), 0), div%nz - 1)
    end function box_of

    pure function region_index(div, ix, iy, iz) result(r)
        type(division_type), intent(in) :: div
        integer, intent(in) :: ix, iy, iz
        integer :: r
        r = 1 + ix + div%nx * (iy + div%ny * iz)
    end function region_index

    subroutine division_free(div)
        type(division_type), intent(inout) :: div
        if (allocated(div%start)) deallocate(div%start, div%members, div%hstart, div%halo_list)
        div%maxbuf = 0
    end subroutine division_free

    !> Bytes held by the division between rebuilds.
    pure function division_bytes(div) result(b)
        type(division_type), intent(in) :: div
        integer(i8) :: b
        b = 0
        if (allocated(div%members)) b = 4_i8 * (size(div%members) + size(div%halo_list) &
            + 2 * size(div%start))
    end function division_bytes

    !> Make the buffer hold at least m particles.
    subroutine buffer_reserve(buf, m, stat)
        type(buffer_type), intent(inout) :: buf
        integer, intent(in) :: m
        integer, intent(out) :: stat
        stat = 0
        if (allocated(buf%gidx)) then
            if (size(buf%gidx) >= m) return
            deallocate(buf%gidx, buf%pos, buf%vel, buf%omega, buf%force, buf%torque, &
                buf%radius, buf%mass, buf%mat)
        end if
        allocate(buf%gidx(m), buf%pos(3, m), buf%vel(3, m), buf%omega(3, m), &
            buf%force(3, m), buf%torque(3, m), buf%radius(m), buf%mass(m), buf%mat(m), &
            stat=stat)
    end subroutine buffer_reserve

    !> Halo in: copy region r's particles, then its halo, into the buffer. With full
    !! false only what the candidate search needs (positions, radii) is copied.
    subroutine buffer_gather(div, r, p, buf, full)
        type(division_type), intent(in) :: div
        integer, intent(in) :: r
        type(particles_type), intent(in) :: p
        type(buffer_type), intent(inout) :: buf
        logical, intent(in) :: full
        integer :: k, l, g
        buf%nown = div%start(r + 1) - div%start(r)
        buf%nb = buf%nown + div%hstart(r + 1) - div%hstart(r)
        do l = 1, buf%nown
            buf%gidx(l) = div%members(div%start(r) + l)
        end do
        do k = 1, buf%nb - buf%nown
            buf%gidx(buf%nown + k) = div%halo_list(div%hstart(r) + k)
        end do
        do l = 1, buf%nb
            g = buf%gidx(l)
            buf%pos(:, l) = p%pos(:, g)
            buf%radius(l) = p%radius(g)
        end do
        if (.not. full) return
        do l = 1, buf%nb
            g = buf%gidx(l)
            buf%vel(:, l) = p%vel(:, g)
            buf%omega(:, l) = p%omega(:, g)
            buf%mass(l) = p%mass(g)
            buf%mat(l) = p%mat(g)
            buf%force(:, l) = 0.0_dp
            buf%torque(:, l) = 0.0_dp
        end do
    end subroutine buffer_gather

    !> Forces out: owned forces to their particles, and the boundary message (the forces
    !! that this region's pairs put on halo particles) delivered to their owners.
    subroutine buffer_return(buf, p, rotation, msg)
        type(buffer_type), intent(in) :: buf
        type(particles_type), intent(inout) :: p
        logical, intent(in) :: rotation
        type(boundary_message_type), intent(inout) :: msg
        integer :: l, k, g, m
        do l = 1, buf%nown
            g = buf%gidx(l)
            p%force(:, g) = p%force(:, g) + buf%force(:, l)
            if (rotation) p%torque(:, g) = p%torque(:, g) + buf%torque(:, l)
        end do
        ! pack the message
        m = buf%nb - buf%nown
        if (.not. allocated(msg%gid)) then
            allocate(msg%gid(max(m, 16)), msg%f(3, max(m, 16)), msg%t(3, max(m, 16)))
        else if (size(msg%gid) < m) then
            deallocate(msg%gid, msg%f, msg%t)
            allocate(msg%gid(m), msg%f(3, m), msg%t(3, m))
        end if
        msg%n = 0
        do l = buf%nown + 1, buf%nb
            if (all(buf%force(:, l) == 0.0_dp) .and. all(buf%torque(:, l) == 0.0_dp)) cycle
            msg%n = msg%n + 1
            msg%gid(msg%n) = buf%gidx(l)
            msg%f(:, msg%n) = buf%force(:, l)
            msg%t(:, msg%n) = buf%torque(:, l)
        end do
        ! deliver it (in an MPI run: send to the owner's rank, which adds on receipt)
        do k = 1, msg%n
            g = msg%gid(k)
            p%force(:, g) = p%force(:, g) + msg%f(:, k)
            if (rotation) p%torque(:, g) = p%torque(:, g) + msg%t(:, k)
        end do
    end subroutine buffer_return
end module hidem_division
