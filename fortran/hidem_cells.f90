!> Transient cell sorting: a hashed, multi-level cell list that exists only inside a
!! candidate rebuild (cells_build at its start, cells_free before it returns).
!!
!! Particles are put in levels by radius (level l holds radii in (rmax/2^l, rmax/2^(l-1)]),
!! each level with its own cell size 2 rmax_l + skin, so a size ratio of 10 or 100 costs
!! no more tests per particle than a monodisperse scene. Cells are keyed by
!! (level, ix, iy, iz) and hashed into 2^k >= 2 n buckets, then counting-sorted: the memory
!! is O(n) whatever the bounding box (a thin shell or fragments flung far away cost no
!! more than a dense block).
module hidem_cells
    use hidem_kinds, only: dp, i4, i8, i1
    implicit none
    private

    public :: cells_type, cells_build, cells_free, cells_candidates, cells_bytes, sort_unique

    integer, parameter :: max_levels = 16

    type :: cells_type
        integer :: nlevel = 0
        integer :: nbucket = 0
        real(dp) :: origin(3) = 0.0_dp
        real(dp) :: csize(max_levels) = 0.0_dp   !< cell edge of each level [m]
        real(dp) :: rmax(max_levels) = 0.0_dp    !< largest radius of each level [m]
        real(dp) :: rtop = 0.0_dp                !< largest radius of all [m]
        integer(i4), allocatable :: start(:)     !< (0:nbucket) first item of each bucket
        integer(i4), allocatable :: item(:)      !< buffer indices sorted by bucket
        integer(i1), allocatable :: level(:)     !< level of each buffer particle
    end type cells_type

contains

    pure function hash_key(l, ix, iy, iz, mask) result(h)
        integer, intent(in) :: l
        integer(i8), intent(in) :: ix, iy, iz, mask
        integer :: h
        h = int(iand(ieor(ieor(ix * 73856093_i8, iy * 19349663_i8), &
            ieor(iz * 83492791_i8, int(l, i8) * 2654435761_i8)), mask))
    end function hash_key

    !> Sort nb particles (positions pos, radii radius) into hashed cells.
    subroutine cells_build(cells, nb, pos, radius, skin, stat)
        type(cells_type), intent(inout) :: cells
        integer, intent(in) :: nb
        real(dp), intent(in) :: pos(3, *), radius(*), skin
        integer, intent(out) :: stat
        integer :: i, l, b, nl
        real(dp) :: rmin, rmax
        integer(i8) :: mask, c(3)
        integer(i4), allocatable :: bucket(:)

        call cells_free(cells)
        stat = 0
        if (nb <= 0) return
        rmin = minval(radius(1:nb))
        rmax = maxval(radius(1:nb))
        cells%rtop = rmax
        nl = 1
        if (rmax > 2.0_dp * rmin) nl = min(max_levels, 1 + floor(log(rmax / rmin) / log(2.0_dp)))
        cells%nlevel = nl
        do l = 1, 3
            cells%origin(l) = minval(pos(l, 1:nb))
        end do
        cells%nbucket = 64
        do while (cells%nbucket < 2 * nb)
            cells%nbucket = 2 * cells%nbucket
        end do
        mask = int(cells%nbucket - 1, i8)
        allocate(cells%start(0:cells%nbucket), cells%item(nb), cells%level(nb), bucket(nb), &
            stat=stat)
        if (stat /= 0) return
        cells%rmax = 0.0_dp
        do i = 1, nb
            l = level_of(radius(i), rmax, nl)
            cells%level(i) = int(l, i1)
            cells%rmax(l) = max(cells%rmax(l), radius(i))
        end do
        do l = 1, nl
            cells%csize(l) = 2.0_dp * cells%rmax(l) + skin
        end do
        cells%start = 0
        do i = 1, nb
            l = cells%level(i)
            c = floor((pos(:, i) - cells%origin) / cells%csize(l), i8)
            b = hash_key(l, c(1), c(2), c(3), mask)
            bucket(i) = b
            cells%start(b + 1) = cells%start(b + 1) + 1
        end do
        do b = 1, cells%nbucket
            cells%start(b) = cells%start(b) + cells%start(b - 1)
        end do
        ! fill (start(b) counts items placed so far, restored afterwards)
        do i = 1, nb
            b = bucket(i)
            cells%start(b) = cells%start(b) + 1
            cells%item(cells%start(b)) = i
        end do
        do b = cells%nbucket, 1, -1
            cells%start(b) = cells%start(b - 1)
        end do
        cells%start(0) = 0
    end subroutine cells_build

    pure function level_of(r, rmax, nl) result(l)
        real(dp), intent(in) :: r, rmax
        integer, intent(in) :: nl
        integer :: l
        if (nl == 1) then
            l = 1
        else
            l = min(nl, 1 + floor(log(rmax / r) / log(2.0_dp)))
        end if
    end function level_of

    !> Free the cells (called before the rebuild returns).
    subroutine cells_free(cells)
        type(cells_type), intent(inout) :: cells
        if (allocated(cells%start)) deallocate(cells%start)
        if (allocated(cells%item)) deallocate(cells%item)
        if (allocated(cells%level)) deallocate(cells%level)
        cells%nlevel = 0
        cells%nbucket = 0
    end subroutine cells_free

    !> Bytes the cells of nb particles take while they exist.
    pure function cells_bytes(nb) result(bytes)
        integer, intent(in) :: nb
        integer(i8) :: bytes, nbk
        nbk = 64
        do while (nbk < 2_i8 * nb)
            nbk = 2 * nbk
        end do
        bytes = 4_i8 * (nbk + 1) + 9_i8 * nb
    end function cells_bytes

    !> Candidates of buffer particle i: every j whose key (gidx(j), or j when ident) is
    !! greater than i's and whose gap |x_i - x_j| - r_i - r_j is below skin. They are
    !! appended after the ncand entries already in cand (keys) and candl (buffer indices),
    !! sorted and unique among themselves; both arrays grow as needed.
    subroutine cells_candidates(cells, i, pos, radius, skin, gidx, ident, ncand, cand, candl)
        type(cells_type), intent(in) :: cells
        integer, intent(in) :: i
        real(dp), intent(in) :: pos(3, *), radius(*), skin
        integer(i4), intent(in) :: gidx(*)
        logical, intent(in) :: ident
        integer, intent(inout) :: ncand
        integer(i4), allocatable, intent(inout) :: cand(:), candl(:)
        integer :: l, b, k, j, n0, nnew
        integer(i8) :: lo(3), hi(3), ix, iy, iz, mask
        integer(i4) :: gi, gj
        real(dp) :: xi(3), reach, d(3), cut

        n0 = ncand
        mask = int(cells%nbucket - 1, i8)
        xi = pos(:, i)
        if (ident) then
            gi = i
        else
            gi = gidx(i)
        end if
        do l = 1, cells%nlevel
            if (cells%rmax(l) <= 0.0_dp) cycle
            reach = radius(i) + cells%rmax(l) + skin
            lo = floor((xi - reach - cells%origin) / cells%csize(l), i8)
            hi = floor((xi + reach - cells%origin) / cells%csize(l), i8)
            do iz = lo(3), hi(3)
                do iy = lo(2), hi(2)
                    do ix = lo(1), hi(1)
                        b = hash_key(l, ix, iy, iz, mask)
                        do k = cells%start(b) + 1, cells%start(b + 1)
                            j = cells%item(k)
                            if (ident) then
                                gj = j
                            else
                                gj = gidx(j)
                            end if
                            if (gj <= gi) cycle
                            if (cells%level(j) /= l) cycle
                            d = pos(:, j) - xi
                            cut = radius(i) + radius(j) + skin
                            if (d(1)**2 + d(2)**2 + d(3)**2 >= cut * cut) cycle
                            ncand = ncand + 1
                            if (ncand > size(cand)) call grow(cand, candl)
                            cand(ncand) = gj
                            candl(ncand) = j
                        end do
                    end do
                end do
            end do
        end do
        nnew = ncand - n0
        call sort_unique(nnew, cand(n0 + 1:), candl(n0 + 1:))
        ncand = n0 + nnew
    end subroutine cells_candidates

    subroutine grow(a, b)
        integer(i4), allocatable, intent(inout) :: a(:), b(:)
        integer(i4), allocatable :: t(:)
        integer :: m
        m = size(a)
        allocate(t(2 * m))
        t(1:m) = a
        call move_alloc(t, a)
        allocate(t(2 * m))
        t(1:m) = b
        call move_alloc(t, b)
    end subroutine grow

    !> Sort keys a(1:n) ascending, carrying b along, and drop repeated keys.
    subroutine sort_unique(n, a, b)
        integer, intent(inout) :: n
        integer(i4), intent(inout) :: a(:), b(:)
        integer :: i, j, m
        integer(i4) :: ta, tb
        if (n <= 1) return
        if (n <= 32) then
            do i = 2, n
                ta = a(i)
                tb = b(i)
                j = i - 1
                do while (j >= 1)
                    if (a(j) <= ta) exit
                    a(j + 1) = a(j)
                    b(j + 1) = b(j)
                    j = j - 1
                end do
                a(j + 1) = ta
                b(j + 1) = tb
            end do
        else
            call heap_sort(n, a, b)
        end if
        m = 1
        do i = 2, n
            if (a(i) /= a(m)) then
                m = m + 1
                a(m) = a(i)
                b(m) = b(i)
            end if
        end do
        n = m
    end subroutine sort_unique

    subroutine heap_sort(n, a, b)
        integer, intent(in) :: n
        integer(i4), intent(inout) :: a(:), b(:)
        integer :: i, last
        integer(i4) :: t
        do i = n / 2, 1, -1
            call sift(i, n)
        end do
        do last = n, 2, -1
            t = a(1); a(1) = a(last); a(last) = t
            t = b(1); b(1) = b(last); b(last) = t
            call sift(1, last - 1)
        end do
    contains
        subroutine sift(start, m)
            integer, intent(in) :: start, m
            integer :: root, child
            integer(i4) :: s
            root = start
            do
                child = 2 * root
                if (child > m) exit
                if (child < m) then
                    if (a(child + 1) > a(child)) child = child + 1
                end if
                if (a(root) >= a(child)) exit
                s = a(root); a(root) = a(child); a(child) = s
                s = b(root); b(root) = b(child); b(child) = s
                root = child
            end do
        end subroutine sift
    end subroutine heap_sort
end module hidem_cells
