!> Spatial sorting of the particles and compaction of the card pool.
!!
!! Every so often (at a candidate rebuild) the particles are put in Morton (Z-curve) order
!! of their cells, so that particles close in space are close in memory, and the cards are
!! moved so that the pool holds them in the order the force phase walks them: chain by
!! chain, partner by partner. The pointer chase of the linked list then reads memory
!! almost sequentially, as a neighbour list would, and partners' attributes are mostly
!! in cache. A card whose pair changes owner (the owner is the lower index) moves to the
!! other chain with its history negated (the spring of i on j is minus that of j on i).
!! Users never see the order: p%uidx keeps each particle's index in the user's arrays.
module hidem_sort
    use hidem_kinds, only: dp, i4, i8, i1
    use hidem_particles, only: particles_type
    use hidem_cards, only: card_type, card_ptr_type, card_pool_type
    implicit none
    private

    public :: spatial_sort, radix_sort, sort_reals

contains

    !> Sort the particles along a Z-curve of cells of edge h [m] and compact the cards.
    !! stat /= 0: not enough memory (nothing changed).
    subroutine spatial_sort(p, heads, pool, h, stat)
        type(particles_type), intent(inout) :: p
        type(card_ptr_type), intent(inout) :: heads(:)
        type(card_pool_type), intent(inout) :: pool
        real(dp), intent(in) :: h
        integer, intent(out) :: stat
        integer(i8), allocatable :: key(:)
        integer(i4), allocatable :: perm(:), inv(:)
        real(dp) :: lo(3)
        integer :: i, n, k
        integer(i8) :: c(3)
        logical :: same

        stat = 0
        n = p%n
        if (n < 2) return
        allocate(key(n), perm(n), stat=stat)
        if (stat /= 0) return
        do k = 1, 3
            lo(k) = minval(p%pos(k, 1:n))
        end do
        do i = 1, n
            c = min(int((p%pos(:, i) - lo) / h, i8), 2097151_i8)
            key(i) = morton(c)
            perm(i) = i
        end do
        call radix_sort(key, perm)
        deallocate(key)
        same = .true.
        do i = 1, n
            if (perm(i) /= i) then
                same = .false.
                exit
            end if
        end do
        if (same) return
        allocate(inv(n), stat=stat)
        if (stat /= 0) return
        do i = 1, n
            inv(perm(i)) = i
        end do
        call compact_cards(heads, pool, n, perm, inv, stat)
        if (stat /= 0) return
        call permute_particles(p, perm)
    end subroutine spatial_sort

    !> Interleave the low 21 bits of three coordinates.
    pure function morton(c) result(m)
        integer(i8), intent(in) :: c(3)
        integer(i8) :: m
        integer :: b
        m = 0
        do b = 0, 20
            m = ior(m, ishft(iand(ishft(c(1), -b), 1_i8), 3 * b))
            m = ior(m, ishft(iand(ishft(c(2), -b), 1_i8), 3 * b + 1))
            m = ior(m, ishft(iand(ishft(c(3), -b), 1_i8), 3 * b + 2))
        end do
    end function morton

    !> Stable LSD radix sort of 64-bit keys carrying idx: non-negative keys, or with
    !! unsigned all 64 bits as an unsigned number.
    subroutine radix_sort(key, idx, unsigned)
        integer(i8), intent(inout) :: key(:)
        integer(i4), intent(inout) :: idx(:)
        logical, intent(in), optional :: unsigned
        integer(i8), allocatable :: kt(:)
        integer(i4), allocatable :: it(:)
        integer(i4) :: cnt(0:65535)
        integer :: m, i, pass, d
        logical :: all_bits
        m = size(key)
        all_bits = .false.
        if (present(unsigned)) all_bits = unsigned
        allocate(kt(m), it(m))
        do pass = 0, 3
            if (.not. all_bits .and. all(ishft(key, -16 * pass) == 0)) exit
            cnt = 0
            do i = 1, m
                d = int(iand(ishft(key(i), -16 * pass), 65535_i8))
                cnt(d) = cnt(d) + 1
            end do
            do i = 1, 65535
                cnt(i) = cnt(i) + cnt(i - 1)
            end do
            do i = m, 1, -1
                d = int(iand(ishft(key(i), -16 * pass), 65535_i8))
                kt(cnt(d)) = key(i)
                it(cnt(d)) = idx(i)
                cnt(d) = cnt(d) - 1
            end do
            key = kt
            idx = it
        end do
    end subroutine radix_sort

    !> Sort real keys ascending carrying idx: the keys are mapped to integers of the same
    !! order (IEEE bits, sign flipped), radix sorted, and mapped back.
    subroutine sort_reals(key, idx)
        real(dp), intent(inout) :: key(:)
        integer(i4), intent(inout) :: idx(:)
        integer(i8), allocatable :: u(:)
        integer :: i
        allocate(u(size(key)))
        do i = 1, size(key)
            u(i) = transfer(key(i), 1_i8)
            if (u(i) < 0) then
                u(i) = not(u(i))
            else
                u(i) = ieor(u(i), ishft(1_i8, 63))
            end if
        end do
        call radix_sort(u, idx, unsigned=.true.)
        do i = 1, size(key)
            if (u(i) < 0) then
                key(i) = transfer(ieor(u(i), ishft(1_i8, 63)), 1.0_dp)
            else
                key(i) = transfer(not(u(i)), 1.0_dp)
            end if
        end do
    end subroutine sort_reals

    !> Move every particle attribute to its new place: new(i) = old(perm(i)).
    subroutine permute_particles(p, perm)
        type(particles_type), intent(inout) :: p
        integer(i4), intent(in) :: perm(:)
        integer :: n
        real(dp), allocatable :: t(:)
        n = size(perm)
        allocate(t(n))
        call v3(p%pos); call v3(p%vel); call v3(p%omega); call v3(p%force)
        call v3(p%torque); call v3(p%pos0)
        call s1(p%radius); call s1(p%mass); call s1(p%inertia)
        call i1d(p%mat); call i1d(p%id); call i1d(p%uidx)
        p%fixed(1:n) = p%fixed(perm)
    contains
        ! one component at a time through one n-long scratch: the sort's transient is
        ! 8n bytes (plus perm and inv), not the 24n of a whole (3, n) copy
        subroutine v3(a)
            real(dp), intent(inout) :: a(:, :)
            integer :: k
            do k = 1, 3
                t(1:n) = a(k, perm)
                a(k, 1:n) = t(1:n)
            end do
        end subroutine v3
        subroutine s1(a)
            real(dp), intent(inout) :: a(:)
            t(1:n) = a(perm)
            a(1:n) = t(1:n)
        end subroutine s1
        subroutine i1d(a)
            integer(i4), intent(inout) :: a(:)
            a(1:n) = a(perm)
        end subroutine i1d
    end subroutine permute_particles

    !> Renumber the cards for the new particle order and store them in the pool in walk
    !! order: slot 1, 2, ... hold the cards of particle 1 (by partner), then particle 2 ...
    subroutine compact_cards(heads, pool, n, perm, inv, stat)
        type(card_ptr_type), intent(inout) :: heads(:)
        type(card_pool_type), intent(inout) :: pool
        integer, intent(in) :: n
        integer(i4), intent(in) :: perm(:), inv(:)
        integer, intent(out) :: stat
        integer(i4), allocatable :: start(:), slot(:), newj(:), target(:)
        integer(i1), allocatable :: flip(:)
        type(card_type), pointer :: c
        integer :: a, o, m, k, q, cap, s, t, own, nh, bs, mask, pos
        integer(i4) :: jn, cj, cf, tj, tf, sw
        real(dp) :: ch(6), th(6)
        integer(i1) :: tfl

        stat = 0
        m = int(pool%nused)
        bs = ishft(1, pool%shift)
        mask = bs - 1
        cap = pool%nblocks * bs
        nh = pool%nhist
        allocate(start(n + 1), slot(max(m, 1)), newj(max(m, 1)), flip(max(m, 1)), &
            target(max(cap, 1)), stat=stat)
        if (stat /= 0) return
        ! count the cards of each new owner
        start = 0
        do o = 1, n
            c => heads(o)%p
            do while (associated(c))
                own = owner_of(c, o)
                start(own + 1) = start(own + 1) + 1
                c => c%next
            end do
        end do
        do a = 1, n
            start(a + 1) = start(a + 1) + start(a)
        end do
        ! place them (start(a) counts up while filling, then is restored)
        do o = 1, n
            c => heads(o)%p
            do while (associated(c))
                own = owner_of(c, o)
                start(own) = start(own) + 1
                pos = start(own)
                slot(pos) = c%slot
                if (c%j < 0) then
                    newj(pos) = c%j
                    flip(pos) = 0
                else
                    jn = inv(c%j)
                    if (jn > inv(o)) then
                        newj(pos) = jn
                        flip(pos) = 0
                    else
                        newj(pos) = inv(o)
                        flip(pos) = 1
                    end if
                end if
                c => c%next
            end do
        end do
        do a = n, 1, -1
            start(a + 1) = start(a)
        end do
        start(1) = 0
        ! each chain in partner order (walls, negative, first)
        do a = 1, n
            do k = start(a) + 2, start(a + 1)
                tj = newj(k)
                s = slot(k)
                tfl = flip(k)
                q = k - 1
                do while (q > start(a))
                    if (newj(q) <= tj) exit
                    newj(q + 1) = newj(q)
                    slot(q + 1) = slot(q)
                    flip(q + 1) = flip(q)
                    q = q - 1
                end do
                newj(q + 1) = tj
                slot(q + 1) = s
                flip(q + 1) = tfl
            end do
        end do
        ! move the card contents: the k-th card in walk order goes to slot k. target(s) is
        ! the destination of the contents of slot s (0: free); it turns negative once moved.
        target = 0
        do k = 1, m
            target(slot(k)) = k
        end do
        do s = 1, cap
            if (target(s) <= 0) cycle
            if (target(s) == s) then
                target(s) = -s
                cycle
            end if
            call load(s, cj, cf, ch)
            t = target(s)
            target(s) = -t
            do
                if (target(t) > 0) then
                    ! slot t holds contents still to move: swap them with the carried ones
                    call load(t, tj, tf, th)
                    call store(t, cj, cf, ch)
                    sw = target(t)
                    target(t) = -sw
                    cj = tj
                    cf = tf
                    ch = th
                    t = sw
                else
                    call store(t, cj, cf, ch)
                    exit
                end if
            end do
        end do
        ! the contents are in walk order: apply the new partners (and flips), relink
        do a = 1, n
            heads(a)%p => null()
            do k = start(a + 1), start(a) + 1, -1
                c => card_at(k)
                c%j = newj(k)
                if (flip(k) /= 0 .and. nh > 0) call negate(k)
                if (k < start(a + 1)) then
                    c%next => card_at(k + 1)
                else
                    c%next => null()
                end if
                heads(a)%p => c
            end do
        end do
        pool%free => null()
        do k = cap, m + 1, -1
            c => card_at(k)
            c%j = 0
            c%next => pool%free
            pool%free => c
        end do
    contains
        integer function owner_of(cc, oo)
            type(card_type), intent(in) :: cc
            integer, intent(in) :: oo
            if (cc%j < 0) then
                owner_of = inv(oo)
            else
                owner_of = min(inv(oo), inv(cc%j))
            end if
        end function owner_of

        function card_at(sl) result(cp)
            integer, intent(in) :: sl
            type(card_type), pointer :: cp
            cp => pool%blocks(ishft(sl - 1, -pool%shift) + 1)%cards(iand(sl - 1, mask) + 1)
        end function card_at

        subroutine load(sl, j, f, hh)
            integer, intent(in) :: sl
            integer(i4), intent(out) :: j, f
            real(dp), intent(out) :: hh(6)
            type(card_type), pointer :: cp
            cp => card_at(sl)
            j = cp%j
            f = cp%flags
            hh = 0.0_dp
            if (nh > 0) hh(1:nh) = pool%blocks(ishft(sl - 1, -pool%shift) + 1)% &
                hist(1:nh, iand(sl - 1, mask) + 1)
        end subroutine load

        subroutine store(sl, j, f, hh)
            integer, intent(in) :: sl
            integer(i4), intent(in) :: j, f
            real(dp), intent(in) :: hh(6)
            type(card_type), pointer :: cp
            cp => card_at(sl)
            cp%j = j
            cp%flags = f
            if (nh > 0) pool%blocks(ishft(sl - 1, -pool%shift) + 1)% &
                hist(1:nh, iand(sl - 1, mask) + 1) = hh(1:nh)
        end subroutine store

        subroutine negate(sl)
            integer, intent(in) :: sl
            associate (hh => pool%blocks(ishft(sl - 1, -pool%shift) + 1)% &
                    hist(1:nh, iand(sl - 1, mask) + 1))
                hh = -hh
            end associate
        end subroutine negate
    end subroutine compact_cards
end module hidem_sort
