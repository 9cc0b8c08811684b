!> The internal division's regions computed on several MPI ranks (hidem_comm), with the
!! same results, bit for bit, as the same regions computed one after another.
!!
!! Every rank holds the whole particle state, plans the same regions from it (the plan
!! is a function of the positions alone) and rebuilds the same cards, so the card pool
!! has the same layout on every rank and each region's force phase reads its cards in
!! the same order as the serial run. A rank computes the forces of its own contiguous
!! share of the regions (par_split, balanced by particle count), then one exchange
!! (par_exchange_forces) gives every rank every region's results: the forces and torques
!! on the region's particles, its boundary message (the forces on its halo), its wall
!! forces and its tallies. The message is then delivered, and the tallies and wall
!! forces summed, in region order on every rank, as the serial run does; the time
!! integration, the guards and the rebuild then run on every rank on the same numbers.
!! The contact histories are updated only by the rank that computes a card; before a
!! rebuild (whose new plan may give a particle to another rank) and before anything
!! that reads them (a snapshot's energies, a checkpoint), par_sync_cards gives every
!! rank the current history of every card.
!! What this costs: the per-step exchange is about 48 bytes per particle of the rank
!! (not only its halo), and each rank integrates every particle (docs/scaling.md).
module hidem_parallel
    use hidem_kinds, only: dp, i4, i8
    use hidem_errors, only: error_type, raise, err_input, err_state
    use hidem_cards, only: card_type, flag_touch
    use hidem_forces, only: force_tally_type
    use hidem_comm, only: comm_type, comm_allgatherv, comm_start, comm_has_mpi
    use hidem_state, only: sim_type
    implicit none
    private

    public :: par_check, par_split, par_exchange_forces, par_sync_cards, par_region_rank
    public :: par_load, par_set_comm, par_balance

contains

    !> Take part in a run on the MPI communicator with Fortran handle handle (-1:
    !! MPI_COMM_WORLD; mpi4py's comm.py2f()). Refused (err_input, nothing changed) by a
    !! build without MPI, for a handle that is not an intra-communicator, and once the
    !! simulation has particles (every rank must build the same state from the start).
    !! A communicator of more than one rank is refused here in this version (the program
    !! runs on several ranks; the Python layer's outputs are not rank-aware yet).
    subroutine par_set_comm(sim, handle, err)
        type(sim_type), intent(inout) :: sim
        integer, intent(in) :: handle
        type(error_type), intent(inout) :: err
        integer :: stat
        character(len=400) :: m
        type(comm_type) :: c
        if (sim%p%n > 0 .or. sim%prepared) then
            call raise(err, err_state, 'the communicator must be given when the ' // &
                'simulation is created, before any particle is added')
            return
        end if
        call comm_start(c, handle, stat, m)
        if (stat /= 0) then
            call raise(err, err_input, m)
            return
        end if
        if (c%size > 1) then
            ! the Python layer's outputs and diagnostics are not rank-aware yet
            write(m, '(a,i0,a,a)') 'a Python run on ', c%size, ' MPI ranks is not in ', &
                'this version: write the input with hidem.io.write_program_input and run ' &
                // 'mpirun -n K hidem-run run.nml (or pass a one-rank communicator)'
            call raise(err, err_state, m)
            return
        end if
        sim%comm = c
    end subroutine par_set_comm

    !> The load balance: ranks, this rank, the largest and the mean particle count of
    !! the ranks' shares at the last split (one rank: n), and of the regions of the
    !! current plan [particles]; has_mpi: this build has MPI.
    subroutine par_balance(sim, has_mpi, ranks, rank, rank_max, rank_mean, reg_max, reg_mean)
        type(sim_type), intent(in) :: sim
        logical, intent(out) :: has_mpi
        integer, intent(out) :: ranks, rank
        real(dp), intent(out) :: rank_max, rank_mean, reg_max, reg_mean
        integer(i8) :: load(max(sim%comm%size, 1))
        integer :: r, nreg
        has_mpi = comm_has_mpi
        ranks = sim%comm%size
        rank = sim%comm%rank
        rank_max = real(sim%p%n, dp)
        rank_mean = real(sim%p%n, dp)
        reg_max = rank_max
        reg_mean = rank_mean
        if (.not. allocated(sim%div%start)) return
        nreg = sim%div%nreg
        if (sim%div%start(nreg + 1) /= sim%p%n) return
        reg_max = 0.0_dp
        do r = 1, nreg
            reg_max = max(reg_max, real(sim%div%start(r + 1) - sim%div%start(r), dp))
        end do
        reg_mean = real(sim%p%n, dp) / nreg
        if (sim%comm%on .and. allocated(sim%comm%rfirst)) then
            call par_load(sim, load)
            rank_max = real(maxval(load), dp)
            rank_mean = real(sim%p%n, dp) / sim%comm%size
        end if
    end subroutine par_balance

    !> Refuse what a run on several ranks cannot do (nothing changed; every rank gives
    !! the same error): fewer regions than ranks, and the features whose state is not
    !! exchanged yet (bonds, sources and sinks, periodic boundaries).
    subroutine par_check(sim, err)
        type(sim_type), intent(in) :: sim
        type(error_type), intent(inout) :: err
        character(len=300) :: m
        if (.not. sim%comm%on) return
        if (sim%div%nreg < sim%comm%size) then
            write(m, '(a,i0,a,i0,a,i0,a,i0,a,i0,a)') 'regions = ', sim%div%nx, ' x ', &
                sim%div%ny, ' x ', sim%div%nz, ' = ', sim%div%nreg, &
                ' is fewer than the ', sim%comm%size, ' MPI ranks: use at least one ' // &
                'region per rank (regions = nx, ny, nz with nx*ny*nz >= ranks)'
            call raise(err, err_input, m)
        else if (sim%bonds%on) then
            call raise(err, err_state, 'bonds cannot run on several MPI ranks in this ' // &
                'version (run them on one rank)')
        else if (sim%src%nsrc + sim%src%nsink + sim%src%nd > 0) then
            call raise(err, err_state, 'sources, sinks and driven regions cannot run on ' // &
                'several MPI ranks in this version (run them on one rank)')
        else if (sim%per%on) then
            call raise(err, err_state, 'periodic boundaries cannot run on several MPI ' // &
                'ranks in this version (run them on one rank)')
        end if
    end subroutine par_check

    !> Share the regions 1..nreg of the current plan among the ranks, contiguous and in
    !! order, by particle count: rank q takes the regions whose middle particle (counted
    !! in region order) falls in q's equal share of the n particles. Every rank computes
    !! the same split from the same plan.
    subroutine par_split(sim)
        type(sim_type), intent(inout) :: sim
        integer :: q, r, nreg, k
        integer(i8) :: n, mid
        nreg = sim%div%nreg
        k = sim%comm%size
        if (allocated(sim%comm%rfirst)) then
            if (size(sim%comm%rfirst) /= k + 1) deallocate(sim%comm%rfirst)
        end if
        if (.not. allocated(sim%comm%rfirst)) allocate(sim%comm%rfirst(k + 1))
        associate (start => sim%div%start, rf => sim%comm%rfirst)
            n = start(nreg + 1)
            rf = nreg + 1
            rf(1) = 1
            q = 0
            do r = 1, nreg
                mid = 2_i8 * start(r) + (start(r + 1) - start(r))
                do while (q < k - 1 .and. mid * k >= 2_i8 * n * (q + 1))
                    q = q + 1
                    rf(q + 1) = r
                end do
            end do
            ! at least one region a rank while there are enough (regions >= ranks)
            do q = k - 1, 1, -1
                rf(q + 1) = min(rf(q + 1), rf(q + 2) - 1)
            end do
            do q = 1, k - 1
                rf(q + 1) = max(rf(q + 1), rf(q) + 1)
            end do
            sim%comm%r0 = rf(sim%comm%rank + 1)
            sim%comm%r1 = rf(sim%comm%rank + 2) - 1
        end associate
    end subroutine par_split

    !> The rank that computes region r (after par_split).
    pure integer function par_region_rank(c, r) result(q)
        type(comm_type), intent(in) :: c
        integer, intent(in) :: r
        q = 0
        do while (q < c%size - 1)
            if (c%rfirst(q + 2) > r) exit
            q = q + 1
        end do
    end function par_region_rank

    !> Particles computed by each rank under the current split: load(q + 1) for rank q.
    subroutine par_load(sim, load)
        type(sim_type), intent(in) :: sim
        integer(i8), intent(out) :: load(:)
        integer :: q
        load = 0
        if (.not. allocated(sim%comm%rfirst) .or. .not. allocated(sim%div%start)) return
        do q = 1, min(size(load), sim%comm%size)
            load(q) = sim%div%start(sim%comm%rfirst(q + 1)) - sim%div%start(sim%comm%rfirst(q))
        end do
    end subroutine par_load

    !> Values region r contributes to the force exchange: the forces (and torques) on its
    !! particles, forces and torques on its halo, its wall forces and torques (nw walls),
    !! its tallies.
    pure integer function region_count(sim, r, nw) result(m)
        type(sim_type), intent(in) :: sim
        integer, intent(in) :: r, nw
        integer :: per
        per = 3
        if (sim%rotation) per = 6
        m = per * (sim%div%start(r + 1) - sim%div%start(r)) &
            + 6 * (sim%div%hstart(r + 1) - sim%div%hstart(r)) + 6 * nw + 8
    end function region_count

    !> After this rank's regions' force phase: every region's results to every rank
    !! (forces and torques on its particles, its part of the boundary message, its wall
    !! forces rwf(:, :, r) and torques rwt, its tally rt(r)), so that every rank then
    !! holds what the serial run holds after the same regions.
    subroutine par_exchange_forces(sim, rt, rwf, rwt)
        type(sim_type), intent(inout) :: sim
        type(force_tally_type), intent(inout) :: rt(:)
        real(dp), intent(inout) :: rwf(:, :, :), rwt(:, :, :)
        integer :: q, r, nw, m, counts(sim%comm%size), total
        nw = size(rwf, 2)
        total = 0
        do q = 1, sim%comm%size
            counts(q) = 0
            do r = sim%comm%rfirst(q), sim%comm%rfirst(q + 1) - 1
                counts(q) = counts(q) + region_count(sim, r, nw)
            end do
            total = total + counts(q)
        end do
        call reserve(sim%comm%sbuf, counts(sim%comm%rank + 1))
        call reserve(sim%comm%rbuf, total)
        m = 0
        do r = sim%comm%r0, sim%comm%r1
            call pack_region(r)
        end do
        call comm_allgatherv(sim%comm, sim%comm%sbuf, counts, sim%comm%rbuf)
        m = 0
        do r = 1, sim%div%nreg
            if (r >= sim%comm%r0 .and. r <= sim%comm%r1) then
                m = m + region_count(sim, r, nw)
            else
                call unpack_region(r)
            end if
        end do
    contains
        subroutine pack_region(r)
            integer, intent(in) :: r
            integer :: l, i, k
            associate (b => sim%comm%sbuf, d => sim%div, p => sim%p, msg => sim%msg)
                do l = d%start(r) + 1, d%start(r + 1)
                    i = d%members(l)
                    b(m + 1:m + 3) = p%force(:, i)
                    m = m + 3
                    if (sim%rotation) then
                        b(m + 1:m + 3) = p%torque(:, i)
                        m = m + 3
                    end if
                end do
                do k = d%hstart(r) + 1, d%hstart(r + 1)
                    b(m + 1:m + 3) = msg%f(:, k)
                    b(m + 4:m + 6) = msg%t(:, k)
                    m = m + 6
                end do
                b(m + 1:m + 3 * nw) = reshape(rwf(:, :, r), [3 * nw])
                m = m + 3 * nw
                b(m + 1:m + 3 * nw) = reshape(rwt(:, :, r), [3 * nw])
                m = m + 3 * nw
                b(m + 1:m + 8) = [rt(r)%edamp, rt(r)%efric, rt(r)%wwall, &
                    real(rt(r)%npair, dp), real(rt(r)%nwall, dp), rt(r)%worst, &
                    real(rt(r)%worst_i, dp), real(rt(r)%worst_j, dp)]
                m = m + 8
            end associate
        end subroutine pack_region

        subroutine unpack_region(r)
            integer, intent(in) :: r
            integer :: l, i, k
            associate (b => sim%comm%rbuf, d => sim%div, p => sim%p, msg => sim%msg)
                do l = d%start(r) + 1, d%start(r + 1)
                    i = d%members(l)
                    p%force(:, i) = b(m + 1:m + 3)
                    m = m + 3
                    if (sim%rotation) then
                        p%torque(:, i) = b(m + 1:m + 3)
                        m = m + 3
                    end if
                end do
                do k = d%hstart(r) + 1, d%hstart(r + 1)
                    msg%gid(k) = d%halo_list(k)
                    msg%f(:, k) = b(m + 1:m + 3)
                    msg%t(:, k) = b(m + 4:m + 6)
                    m = m + 6
                end do
                rwf(:, :, r) = reshape(b(m + 1:m + 3 * nw), [3, nw])
                m = m + 3 * nw
                rwt(:, :, r) = reshape(b(m + 1:m + 3 * nw), [3, nw])
                m = m + 3 * nw
                rt(r)%edamp = b(m + 1)
                rt(r)%efric = b(m + 2)
                rt(r)%wwall = b(m + 3)
                rt(r)%npair = int(b(m + 4), i8)
                rt(r)%nwall = int(b(m + 5), i8)
                rt(r)%worst = b(m + 6)
                rt(r)%worst_i = int(b(m + 7), i4)
                rt(r)%worst_j = int(b(m + 8), i4)
                m = m + 8
            end associate
        end subroutine unpack_region
    end subroutine par_exchange_forces

    !> Give every rank the current contact history (and touch flag) of every card: each
    !! card is current on the rank that computes its owner's region (the chains are the
    !! same on every rank). Called before a rebuild and before the histories are read.
    !! Nothing to do before the first plan.
    subroutine par_sync_cards(sim)
        type(sim_type), intent(inout) :: sim
        integer :: q, r, m, total, per, counts(sim%comm%size)
        integer, allocatable :: rc(:)
        if (.not. sim%comm%on) return
        if (.not. allocated(sim%div%start) .or. .not. allocated(sim%comm%rfirst)) return
        if (sim%div%start(sim%div%nreg + 1) /= sim%p%n) return
        per = sim%pool%nhist + 1
        allocate(rc(sim%div%nreg))
        do r = 1, sim%div%nreg
            rc(r) = per * cards_of(r)
        end do
        total = 0
        do q = 1, sim%comm%size
            counts(q) = sum(rc(sim%comm%rfirst(q):sim%comm%rfirst(q + 1) - 1))
            total = total + counts(q)
        end do
        call reserve(sim%comm%sbuf, counts(sim%comm%rank + 1))
        call reserve(sim%comm%rbuf, total)
        m = 0
        do r = sim%comm%r0, sim%comm%r1
            call walk(r, .true.)
        end do
        call comm_allgatherv(sim%comm, sim%comm%sbuf, counts, sim%comm%rbuf)
        m = 0
        do r = 1, sim%div%nreg
            if (r >= sim%comm%r0 .and. r <= sim%comm%r1) then
                m = m + rc(r)
            else
                call walk(r, .false.)
            end if
        end do
    contains
        integer function cards_of(r) result(nc)
            integer, intent(in) :: r
            integer :: l
            type(card_type), pointer :: c
            nc = 0
            do l = sim%div%start(r) + 1, sim%div%start(r + 1)
                c => sim%heads(sim%div%members(l))%p
                do while (associated(c))
                    nc = nc + 1
                    c => c%next
                end do
            end do
        end function cards_of

        !> Region r's cards in chain order: into sbuf (pack) or from rbuf.
        subroutine walk(r, pack)
            integer, intent(in) :: r
            logical, intent(in) :: pack
            integer :: l, b, k, nh
            type(card_type), pointer :: c
            nh = sim%pool%nhist
            do l = sim%div%start(r) + 1, sim%div%start(r + 1)
                c => sim%heads(sim%div%members(l))%p
                do while (associated(c))
                    b = ishft(c%slot - 1, -sim%pool%shift) + 1
                    k = iand(c%slot - 1, ishft(1, sim%pool%shift) - 1) + 1
                    if (pack) then
                        if (nh > 0) sim%comm%sbuf(m + 1:m + nh) = sim%pool%blocks(b)%hist(:, k)
                        sim%comm%sbuf(m + nh + 1) = merge(1.0_dp, 0.0_dp, &
                            iand(c%flags, flag_touch) /= 0)
                    else
                        if (nh > 0) sim%pool%blocks(b)%hist(:, k) = sim%comm%rbuf(m + 1:m + nh)
                        if (sim%comm%rbuf(m + nh + 1) /= 0.0_dp) then
                            c%flags = ior(c%flags, flag_touch)
                        else
                            c%flags = iand(c%flags, not(flag_touch))
                        end if
                    end if
                    m = m + nh + 1
                    c => c%next
                end do
            end do
        end subroutine walk
    end subroutine par_sync_cards

    !> Make buf hold at least m values (kept between calls: the exchange of every step
    !! reuses it).
    subroutine reserve(buf, m)
        real(dp), allocatable, intent(inout) :: buf(:)
        integer, intent(in) :: m
        if (allocated(buf)) then
            if (size(buf) >= m) return
            deallocate(buf)
        end if
        allocate(buf(max(m, 1)))
    end subroutine reserve
end module hidem_parallel
