!> Internal division: the domain is cut into sub-regions that are computed one after
!! another in the memory of one machine (HiDEM's serial internal division).
!!
!! At each candidate rebuild the regions are laid anew over the particles by recursive
!! quantile cuts: nx slabs along x with equal particle counts, each slab cut into ny
!! columns along y, each column into nz boxes along z. The regions so follow the occupied
!! volume and hold about n / (nx ny nz) particles each however the particles spread
!! (a fragment flung far away moves a cut, it does not empty the other regions), which
!! bounds the working memory. Every particle is owned by the region whose box holds its
!! centre. A region's halo is every particle of another region within
!! halo = 2 rmax + skin of its box: all the partners its particles can have until the
!! next rebuild. Per region and per step:
!!   halo_gather  -- halo in: copy the halo particles' state into the halo slots that
!!                   follow the particles in the particle arrays (the region's own
!!                   particles stay where they are, as a rank's own arrays would)
!!   (forces of the region's cards, see hidem_forces)
!!   halo_pack    -- forces out: the forces that this region's pairs put on halo slots,
!!                   packed as an explicit message (global index, force, torque);
!!   message_deliver (after all regions, in region order) adds them to the owners.
!! The regions of one step are independent until the delivery, so they run on several
!! threads (OpenMP), each with its own halo slots, and give the same sums in the same
!! order whatever the thread count.
!! Nothing but those two copies passes between regions, so a region can later live in
!! another process (MPI): the gather becomes a receive, the message a send. At a rebuild,
!! buffer_gather copies a region's particles and halo (positions, radii) into a scratch
!! buffer for its transient cells. division_segments lists, for each region, the runs of
!! the card pool whose cards its particles own, so that its force phase reads the pool in
!! memory order as the undivided one does (hidem_forces).
module hidem_division
    use hidem_kinds, only: dp, i4, i8, i1
    use hidem_particles, only: particles_type
    use hidem_sort, only: sort_reals
    use hidem_cards, only: card_pool_type, card_ptr_type, chain_owners, card_owner
    use hidem_periodic, only: periodic_type, periodic_images, periodic_shift, no_shift
    implicit none
    private

    public :: division_type, buffer_type, boundary_message_type
    public :: division_plan, division_free, buffer_gather, division_bytes
    public :: buffer_reserve, buffer_bytes, halo_gather, halo_pack, max_halo
    public :: message_reserve, message_deliver, halo_clear, division_segments
    public :: message_bytes, message_entry_bytes

    type :: division_type
        integer :: nx = 1, ny = 1, nz = 1
        integer :: nreg = 1
        real(dp) :: halo = 0.0_dp                !< halo width [m]
        real(dp), allocatable :: xcut(:)         !< (0:nx) slab bounds
        real(dp), allocatable :: ycut(:, :)      !< (0:ny, nx) column bounds in each slab
        real(dp), allocatable :: zcut(:, :, :)   !< (0:nz, ny, nx) box bounds in each column
        integer(i4), allocatable :: start(:)     !< (nreg+1): region r owns members(start(r)+1:start(r+1))
        integer(i4), allocatable :: members(:)   !< particle indices grouped by region
        integer(i4), allocatable :: hstart(:)    !< (nreg+1) offsets into halo_list
        integer(i4), allocatable :: halo_list(:) !< halo particles of each region
        integer(i1), allocatable :: hshift(:)    !< periodic runs only: the image shift code
                                                 !< of each halo entry (hidem_periodic)
        integer :: maxbuf = 0                    !< largest owned + halo count
        integer(i4), allocatable :: sstart(:)    !< (nreg+1): region r's runs of cards are
                                                 !< seg(:, sstart(r)+1:sstart(r+1))
        integer(i4), allocatable :: seg(:, :)    !< (2, nseg): first and last pool slot - 1
        logical :: segs = .false.                !< seg is current (division_segments)
    end type division_type

    !> The rebuild scratch of one region: owned particles 1..nown, then the halo.
    type :: buffer_type
        integer :: nown = 0, nb = 0
        integer(i4), allocatable :: gidx(:)
        real(dp), allocatable :: pos(:, :), radius(:)
    end type buffer_type

    !> Forces of boundary-crossing pairs, sent to the owners of the halo particles.
    type :: boundary_message_type
        integer :: n = 0
        integer(i4), allocatable :: gid(:)
        real(dp), allocatable :: f(:, :), t(:, :)
    end type boundary_message_type

    !> Bytes of one entry of the boundary message: the owner's index, force and torque.
    integer(i8), parameter :: message_entry_bytes = 4 + 2 * 3 * 8

contains

    !> Lay the regions over the particles 1..n at pos(:, 1:n) [m] and find owners and
    !! halos (halo: reach [m]). The cuts are the
    !! quantiles of a deterministic sample of at most max_sample particles, so planning
    !! needs no memory proportional to n beyond the member and halo lists it keeps.
    !! With per (periodic axes on), the periodic images of the particles near the box's
    !! faces join the halos of the regions within reach of them, their shift codes in
    !! hshift (an image can be in its own particle's region).
    subroutine division_plan(div, n, pos, halo, stat, per)
        type(division_type), intent(inout) :: div
        integer, intent(in) :: n
        real(dp), intent(in) :: pos(:, :)
        real(dp), intent(in) :: halo
        integer, intent(out) :: stat
        type(periodic_type), intent(in), optional :: per
        integer, parameter :: max_sample = 32768
        integer :: i, r, nreg, ix, iy, jx, jy, jz, pass, k, a, b, ns, stride, own
        integer :: xlo, xhi, ylo, yhi, zlo, zhi, nimg, im, icode(26)
        real(dp) :: d(3), blo(3), bhi(3), x(3), ximg(3, 26)
        logical :: periodic
        integer(i4), allocatable :: cnt(:), idx(:)
        real(dp), allocatable :: key(:)

        stat = 0
        periodic = .false.
        if (present(per)) periodic = per%on
        nreg = div%nx * div%ny * div%nz
        div%nreg = nreg
        call division_free(div)
        div%halo = halo
        stride = max(1, (n + max_sample - 1) / max_sample)
        ns = (n + stride - 1) / stride
        allocate(div%xcut(0:div%nx), div%ycut(0:div%ny, div%nx), &
            div%zcut(0:div%nz, div%ny, div%nx), div%start(nreg + 1), div%members(n), &
            div%hstart(nreg + 1), cnt(nreg), idx(ns), key(ns), stat=stat)
        if (stat /= 0) return
        ! recursive quantile cuts of the sample: x over all, y in each slab, z in each column
        do i = 1, ns
            idx(i) = 1 + (i - 1) * stride
        end do
        call cut_axis(1, ns, 1, div%nx, div%xcut)
        do ix = 1, div%nx
            call range_of(ix, div%nx, ns, a, b)
            call cut_axis(a, b, 2, div%ny, div%ycut(:, ix))
            do iy = 1, div%ny
                call range_of(iy, div%ny, b - a + 1, k, i)
                call cut_axis(a + k - 1, a + i - 1, 3, div%nz, div%zcut(:, iy, ix))
            end do
        end do
        ! owners: count, then fill (the region is recomputed rather than stored)
        cnt = 0
        do i = 1, n
            r = region_of(pos(:, i))
            cnt(r) = cnt(r) + 1
        end do
        div%start(1) = 0
        do r = 1, nreg
            div%start(r + 1) = div%start(r) + cnt(r)
        end do
        cnt = 0
        do i = 1, n
            r = region_of(pos(:, i))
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
                if (stat == 0 .and. periodic) &
                    allocate(div%hshift(max(div%hstart(nreg + 1), 1)), stat=stat)
                if (stat /= 0) return
                cnt = 0
            end if
            do i = 1, n
                own = region_of(pos(:, i))
                nimg = 0
                if (periodic) call periodic_images(per, pos(:, i), halo, nimg, icode, ximg)
                ! the particle itself (im = 0), then its periodic images
                do im = 0, nimg
                    if (im == 0) then
                        x = pos(:, i)
                    else
                        x = ximg(:, im)
                    end if
                    call halo_of(x, im == 0)
                end do
            end do
        end do
        div%maxbuf = 0
        do r = 1, nreg
            div%maxbuf = max(div%maxbuf, div%start(r + 1) - div%start(r) &
                + div%hstart(r + 1) - div%hstart(r))
        end do
    contains
        !> Enter the copy at x (itself: not in its own region) in the halos within reach.
        subroutine halo_of(x, itself)
            real(dp), intent(in) :: x(3)
            logical, intent(in) :: itself
            xlo = find_bin(div%xcut, div%nx, x(1) - halo)
            xhi = find_bin(div%xcut, div%nx, x(1) + halo)
            do jx = xlo, xhi
                ylo = find_bin(div%ycut(:, jx), div%ny, x(2) - halo)
                yhi = find_bin(div%ycut(:, jx), div%ny, x(2) + halo)
                do jy = ylo, yhi
                    zlo = find_bin(div%zcut(:, jy, jx), div%nz, x(3) - halo)
                    zhi = find_bin(div%zcut(:, jy, jx), div%nz, x(3) + halo)
                    do jz = zlo, zhi
                        r = region_index(div, jx, jy, jz)
                        if (itself .and. r == own) cycle
                        blo = [div%xcut(jx - 1), div%ycut(jy - 1, jx), div%zcut(jz - 1, jy, jx)]
                        bhi = [div%xcut(jx), div%ycut(jy, jx), div%zcut(jz, jy, jx)]
                        d = max(blo - x, 0.0_dp, x - bhi)
                        if (d(1)**2 + d(2)**2 + d(3)**2 >= halo * halo) cycle
                        cnt(r) = cnt(r) + 1
                        if (pass == 2) then
                            div%halo_list(div%hstart(r) + cnt(r)) = i
                            if (periodic) then
                                if (itself) then
                                    div%hshift(div%hstart(r) + cnt(r)) = int(no_shift, i1)
                                else
                                    div%hshift(div%hstart(r) + cnt(r)) = int(icode(im), i1)
                                end if
                            end if
                        end if
                    end do
                end do
            end do
        end subroutine halo_of

        integer function region_of(x)
            real(dp), intent(in) :: x(3)
            integer :: bx, by, bz
            bx = find_bin(div%xcut, div%nx, x(1))
            by = find_bin(div%ycut(:, bx), div%ny, x(2))
            bz = find_bin(div%zcut(:, by, bx), div%nz, x(3))
            region_of = region_index(div, bx, by, bz)
        end function region_of

        !> Sort idx(aa:bb) by coordinate ax and set the m + 1 bounds of m equal-count bins
        !! (outer bounds -huge and +huge, inner bounds halfway between neighbours).
        subroutine cut_axis(aa, bb, ax, m, cut)
            integer, intent(in) :: aa, bb, ax, m
            real(dp), intent(out) :: cut(0:m)
            integer :: q, c, lo_, hi_, cnt_
            cut(0) = -huge(1.0_dp)
            cut(m) = huge(1.0_dp)
            cnt_ = bb - aa + 1
            if (m == 1) return
            if (cnt_ <= 0) then
                cut(1:m - 1) = 0.0_dp
                return
            end if
            do c = aa, bb
                key(c) = pos(ax, idx(c))
            end do
            call sort_reals(key(aa:bb), idx(aa:bb))
            do q = 1, m - 1
                call range_of(q, m, cnt_, lo_, hi_)
                if (hi_ < cnt_) then
                    cut(q) = 0.5_dp * (key(aa + hi_ - 1) + key(aa + hi_))
                else
                    cut(q) = key(bb)
                end if
            end do
        end subroutine cut_axis
    end subroutine division_plan

    !> Items lo..hi (1-based within a count of cnt) of bin q of m equal bins.
    pure subroutine range_of(q, m, cnt, lo, hi)
        integer, intent(in) :: q, m, cnt
        integer, intent(out) :: lo, hi
        lo = int((int(q - 1, i8) * cnt) / m) + 1
        hi = int((int(q, i8) * cnt) / m)
    end subroutine range_of

    !> Bin of x among bounds cut(0:m) (cut(k-1) <= x < cut(k)), clamped to 1..m.
    pure function find_bin(cut, m, x) result(k)
        integer, intent(in) :: m
        real(dp), intent(in) :: cut(0:m), x
        integer :: k, lo, hi, mid
        lo = 1
        hi = m
        do while (lo < hi)
            mid = (lo + hi) / 2
            if (x < cut(mid)) then
                hi = mid
            else
                lo = mid + 1
            end if
        end do
        k = lo
    end function find_bin

    pure function region_index(div, ix, iy, iz) result(r)
        type(division_type), intent(in) :: div
        integer, intent(in) :: ix, iy, iz
        integer :: r
        r = ix + div%nx * ((iy - 1) + div%ny * (iz - 1))
    end function region_index

    subroutine division_free(div)
        type(division_type), intent(inout) :: div
        if (allocated(div%start)) deallocate(div%start)
        if (allocated(div%members)) deallocate(div%members)
        if (allocated(div%hstart)) deallocate(div%hstart)
        if (allocated(div%halo_list)) deallocate(div%halo_list)
        if (allocated(div%hshift)) deallocate(div%hshift)
        if (allocated(div%xcut)) deallocate(div%xcut, div%ycut, div%zcut)
        if (allocated(div%sstart)) deallocate(div%sstart)
        if (allocated(div%seg)) deallocate(div%seg)
        div%segs = .false.
        div%maxbuf = 0
    end subroutine division_free

    !> The runs of the card pool owned by each region: seg(:, sstart(r)+1:sstart(r+1))
    !! are first and last slots - 1 of runs of consecutive pool slots, within one block,
    !! whose cards in use all belong to particles of region r (free cards, j = 0, may lie
    !! between them). Writes the owners into the cards first (chain_owners) when they are
    !! not current. div%segs says whether it succeeded (stat /= 0: no memory for the
    !! lists; the force phase then walks the chains). Transient: 4 bytes per particle.
    subroutine division_segments(div, pool, heads, n, stat)
        type(division_type), intent(inout) :: div
        type(card_pool_type), intent(inout) :: pool
        type(card_ptr_type), intent(in) :: heads(:)
        integer, intent(in) :: n
        integer, intent(out) :: stat
        integer(i4), allocatable :: reg(:), cnt(:)
        integer :: r, q, pass, b, k, bsz, cur, slot, nseg
        div%segs = .false.
        stat = 0
        if (.not. allocated(div%start)) return
        if (.not. pool%owners) call chain_owners(pool, heads, n)
        if (.not. pool%owners) return
        allocate(reg(n), cnt(div%nreg + 1), stat=stat)
        if (stat /= 0) return
        do r = 1, div%nreg
            do q = div%start(r) + 1, div%start(r + 1)
                reg(div%members(q)) = r
            end do
        end do
        bsz = ishft(1, pool%shift)
        ! pass 1 counts each region's runs, pass 2 writes them
        do pass = 1, 2
            cnt = 0
            do b = 1, pool%nblocks
                cur = 0
                do k = 1, bsz
                    if (pool%blocks(b)%cards(k)%j == 0) cycle
                    r = reg(card_owner(pool%blocks(b)%cards(k)))
                    slot = (b - 1) * bsz + k - 1
                    if (r /= cur) then
                        cnt(r) = cnt(r) + 1
                        cur = r
                        if (pass == 2) div%seg(1, div%sstart(r) + cnt(r)) = slot
                    end if
                    if (pass == 2) div%seg(2, div%sstart(r) + cnt(r)) = slot
                end do
            end do
            if (pass == 1) then
                nseg = sum(cnt(1:div%nreg))
                if (allocated(div%sstart)) deallocate(div%sstart)
                if (allocated(div%seg)) deallocate(div%seg)
                allocate(div%sstart(div%nreg + 1), div%seg(2, max(nseg, 1)), stat=stat)
                if (stat /= 0) return
                div%sstart(1) = 0
                do r = 1, div%nreg
                    div%sstart(r + 1) = div%sstart(r) + cnt(r)
                end do
            end if
        end do
        div%segs = .true.
    end subroutine division_segments

    !> Bytes held by the division between rebuilds.
    pure function division_bytes(div) result(b)
        type(division_type), intent(in) :: div
        integer(i8) :: b
        b = 0
        if (allocated(div%members)) b = 4_i8 * (size(div%members) + size(div%halo_list) &
            + 2 * size(div%start))
        if (allocated(div%seg)) b = b + 4_i8 * (size(div%seg) + size(div%sstart))
    end function division_bytes

    !> Bytes held by the boundary message.
    pure function message_bytes(msg) result(b)
        type(boundary_message_type), intent(in) :: msg
        integer(i8) :: b
        b = 0
        if (allocated(msg%gid)) b = message_entry_bytes * size(msg%gid)
    end function message_bytes

    !> Bytes of a rebuild scratch buffer for m particles.
    pure function buffer_bytes(m) result(b)
        integer, intent(in) :: m
        integer(i8) :: b
        b = int(m, i8) * (4 + 4 * 8)
    end function buffer_bytes

    !> The largest halo of any region.
    pure function max_halo(div) result(m)
        type(division_type), intent(in) :: div
        integer :: m
        m = 0
        if (allocated(div%hstart)) m = maxval(div%hstart(2:) - div%hstart(:size(div%hstart) - 1))
    end function max_halo

    !> Make the buffer hold at least m particles.
    subroutine buffer_reserve(buf, m, stat)
        type(buffer_type), intent(inout) :: buf
        integer, intent(in) :: m
        integer, intent(out) :: stat
        stat = 0
        if (allocated(buf%gidx)) then
            if (size(buf%gidx) >= m) return
            deallocate(buf%gidx, buf%pos, buf%radius)
        end if
        allocate(buf%gidx(m), buf%pos(3, m), buf%radius(m), stat=stat)
    end subroutine buffer_reserve

    !> Rebuild scratch: copy region r's particles, then its halo (positions, radii).
    !! With per, a periodic image's position is shifted (hshift).
    subroutine buffer_gather(div, r, p, buf, per)
        type(division_type), intent(in) :: div
        integer, intent(in) :: r
        type(particles_type), intent(in) :: p
        type(buffer_type), intent(inout) :: buf
        type(periodic_type), intent(in), optional :: per
        integer :: k, l, g
        real(dp) :: dx(3), dv(3)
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
        if (present(per)) then
            if (per%on) then
                do k = 1, buf%nb - buf%nown
                    call periodic_shift(per, int(div%hshift(div%hstart(r) + k)), dx, dv)
                    buf%pos(:, buf%nown + k) = buf%pos(:, buf%nown + k) + dx
                end do
            end if
        end if
    end subroutine buffer_gather

    !> Halo in: copy region r's halo particles into the slots p%n + base + 1, + 2, ...
    !! (a thread's own slots: base = thread * max_halo; particles_reserve makes them).
    !! With per, periodic images are shifted by the box vector (and, Lees-Edwards,
    !! move with the velocity offset of their shift).
    subroutine halo_gather(div, r, p, rotation, base, per)
        type(division_type), intent(in) :: div
        integer, intent(in) :: r, base
        type(particles_type), intent(inout) :: p
        logical, intent(in) :: rotation
        type(periodic_type), intent(in), optional :: per
        integer :: k, g, s, c
        real(dp) :: dx(3), dv(3)
        do k = 1, div%hstart(r + 1) - div%hstart(r)
            g = div%halo_list(div%hstart(r) + k)
            s = p%n + base + k
            p%pos(:, s) = p%pos(:, g)
            p%vel(:, s) = p%vel(:, g)
            p%omega(:, s) = p%omega(:, g)
            p%radius(s) = p%radius(g)
            p%mass(s) = p%mass(g)
            p%mat(s) = p%mat(g)
            p%fixed(s) = p%fixed(g)
            p%force(:, s) = 0.0_dp
            if (rotation) p%torque(:, s) = 0.0_dp
        end do
        if (.not. present(per)) return
        if (.not. per%on) return
        do k = 1, div%hstart(r + 1) - div%hstart(r)
            c = div%hshift(div%hstart(r) + k)
            if (c == no_shift) cycle
            s = p%n + base + k
            call periodic_shift(per, c, dx, dv)
            p%pos(:, s) = p%pos(:, s) + dx
            p%vel(:, s) = p%vel(:, s) + dv
        end do
    end subroutine halo_gather

    !> Forces out: pack the forces on region r's halo slots (p%n + base + k) into the
    !! boundary message, at the region's place in it (msg%f(:, hstart(r) + k)).
    subroutine halo_pack(div, r, p, rotation, base, msg)
        type(division_type), intent(in) :: div
        integer, intent(in) :: r, base
        type(particles_type), intent(in) :: p
        logical, intent(in) :: rotation
        type(boundary_message_type), intent(inout) :: msg
        integer :: k, s, q
        do k = 1, div%hstart(r + 1) - div%hstart(r)
            s = p%n + base + k
            q = div%hstart(r) + k
            msg%gid(q) = div%halo_list(q)
            msg%f(:, q) = p%force(:, s)
            if (rotation) then
                msg%t(:, q) = p%torque(:, s)
            else
                msg%t(:, q) = 0.0_dp
            end if
        end do
    end subroutine halo_pack

    !> Region r has no particles of its own, so nothing in its halo is loaded: its part
    !! of the message carries zeros.
    subroutine halo_clear(div, r, msg)
        type(division_type), intent(in) :: div
        integer, intent(in) :: r
        type(boundary_message_type), intent(inout) :: msg
        integer :: q
        do q = div%hstart(r) + 1, div%hstart(r + 1)
            msg%gid(q) = div%halo_list(q)
            msg%f(:, q) = 0.0_dp
            msg%t(:, q) = 0.0_dp
        end do
    end subroutine halo_clear

    !> Make the message hold every region's halo (its size is the sum of the halos).
    subroutine message_reserve(div, msg, stat)
        type(division_type), intent(in) :: div
        type(boundary_message_type), intent(inout) :: msg
        integer, intent(out) :: stat
        integer :: m
        stat = 0
        m = max(div%hstart(div%nreg + 1), 1)
        msg%n = div%hstart(div%nreg + 1)
        if (allocated(msg%gid)) then
            if (size(msg%gid) >= m) return
            deallocate(msg%gid, msg%f, msg%t)
        end if
        allocate(msg%gid(m), msg%f(3, m), msg%t(3, m), stat=stat)
    end subroutine message_reserve

    !> Deliver the message to the owners of the halo particles, region by region in
    !! order (in an MPI run: each region's part is sent to its owners' ranks). The order
    !! is fixed, so the sums do not depend on which thread computed which region.
    subroutine message_deliver(msg, p, rotation)
        type(boundary_message_type), intent(in) :: msg
        type(particles_type), intent(inout) :: p
        logical, intent(in) :: rotation
        integer :: k, g
        do k = 1, msg%n
            g = msg%gid(k)
            p%force(:, g) = p%force(:, g) + msg%f(:, k)
            if (rotation) p%torque(:, g) = p%torque(:, g) + msg%t(:, k)
        end do
    end subroutine message_deliver
end module hidem_division
