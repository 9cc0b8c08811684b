!> The particles as a structure of arrays, xyz first: pos(3, n) is the memory of a
!! C-ordered NumPy (n, 3) array.
module hidem_particles
    use hidem_kinds, only: dp, i4, i1
    implicit none
    private

    public :: particles_type, particles_allocate, particles_bytes, particles_reserve
    public :: particles_bounds, particles_move

    type :: particles_type
        integer :: n = 0                         !< number of particles
        integer :: cap = 0                       !< allocated slots: n particles, then halo slots
        real(dp), allocatable :: pos(:, :)       !< position [m]
        real(dp), allocatable :: vel(:, :)       !< velocity [m/s]
        real(dp), allocatable :: omega(:, :)     !< angular velocity [rad/s]
        real(dp), allocatable :: force(:, :)     !< total contact force [N]
        real(dp), allocatable :: torque(:, :)    !< total contact torque [N m]
        real(dp), allocatable :: pos0(:, :)      !< position at the last candidate rebuild [m]
        real(dp), allocatable :: radius(:)       !< radius [m]
        real(dp), allocatable :: mass(:)         !< mass [kg]
        real(dp), allocatable :: inertia(:)      !< moment of inertia 2/5 m r^2 [kg m^2]
        integer(i4), allocatable :: mat(:)       !< material index (1-based)
        integer(i4), allocatable :: id(:)        !< persistent particle id
        integer(i4), allocatable :: uidx(:)      !< the particle's index in the user's arrays
                                                 !! (the core reorders particles in space)
        integer(i1), allocatable :: fixed(:)     !< 1: motion prescribed (velocity kept)
    end type particles_type

contains

    !> Allocate every array for n particles (zeroed), with room for cap slots in all
    !! (default n; the slots beyond n take a division's halo without growing the arrays).
    subroutine particles_allocate(p, n, stat, cap)
        type(particles_type), intent(inout) :: p
        integer, intent(in) :: n
        integer, intent(out) :: stat
        integer, intent(in), optional :: cap
        integer :: s(13), i, m
        if (allocated(p%pos)) deallocate(p%pos, p%vel, p%omega, p%force, p%torque, p%pos0, &
            p%radius, p%mass, p%inertia, p%mat, p%id, p%fixed, p%uidx)
        m = n
        if (present(cap)) m = max(n, cap)
        s = 0
        allocate(p%pos(3, m), stat=s(1))
        allocate(p%vel(3, m), stat=s(2))
        allocate(p%omega(3, m), stat=s(3))
        allocate(p%force(3, m), stat=s(4))
        allocate(p%torque(3, m), stat=s(5))
        allocate(p%pos0(3, m), stat=s(6))
        allocate(p%radius(m), stat=s(7))
        allocate(p%mass(m), stat=s(8))
        allocate(p%inertia(m), stat=s(9))
        allocate(p%mat(m), stat=s(10))
        allocate(p%id(m), stat=s(11))
        allocate(p%fixed(m), stat=s(12))
        allocate(p%uidx(m), stat=s(13))
        stat = maxval(s)
        if (stat /= 0) return
        p%n = n
        p%cap = m
        p%pos = 0; p%vel = 0; p%omega = 0; p%force = 0; p%torque = 0; p%pos0 = 0
        p%radius = 0; p%mass = 0; p%inertia = 0; p%mat = 1; p%id = 0; p%fixed = 0
        do i = 1, n
            p%uidx(i) = i
        end do
    end subroutine particles_allocate

    !> Make room for at least cap slots (the particles 1..n keep their values; the slots
    !! beyond n hold a region's halo during internal division).
    subroutine particles_reserve(p, cap, stat)
        type(particles_type), intent(inout) :: p
        integer, intent(in) :: cap
        integer, intent(out) :: stat
        stat = 0
        if (cap <= p%cap) return
        call grow2(p%pos); call grow2(p%vel); call grow2(p%omega); call grow2(p%force)
        call grow2(p%torque); call grow2(p%pos0)
        call grow1(p%radius); call grow1(p%mass); call grow1(p%inertia)
        call growi(p%mat); call growi(p%id); call growi(p%uidx)
        call growb(p%fixed)
        if (stat == 0) p%cap = cap
    contains
        subroutine grow2(a)
            real(dp), allocatable, intent(inout) :: a(:, :)
            real(dp), allocatable :: t(:, :)
            if (stat /= 0) return
            allocate(t(3, cap), stat=stat)
            if (stat /= 0) return
            t(:, 1:p%n) = a(:, 1:p%n)
            t(:, p%n + 1:) = 0.0_dp
            call move_alloc(t, a)
        end subroutine grow2
        subroutine grow1(a)
            real(dp), allocatable, intent(inout) :: a(:)
            real(dp), allocatable :: t(:)
            if (stat /= 0) return
            allocate(t(cap), stat=stat)
            if (stat /= 0) return
            t(1:p%n) = a(1:p%n)
            t(p%n + 1:) = 0.0_dp
            call move_alloc(t, a)
        end subroutine grow1
        subroutine growi(a)
            integer(i4), allocatable, intent(inout) :: a(:)
            integer(i4), allocatable :: t(:)
            if (stat /= 0) return
            allocate(t(cap), stat=stat)
            if (stat /= 0) return
            t(1:p%n) = a(1:p%n)
            t(p%n + 1:) = 1
            call move_alloc(t, a)
        end subroutine growi
        subroutine growb(a)
            integer(i1), allocatable, intent(inout) :: a(:)
            integer(i1), allocatable :: t(:)
            if (stat /= 0) return
            allocate(t(cap), stat=stat)
            if (stat /= 0) return
            t(1:p%n) = a(1:p%n)
            t(p%n + 1:) = 0
            call move_alloc(t, a)
        end subroutine growb
    end subroutine particles_reserve

    !> Hand every array of src to dst (no copy; dst's old arrays are freed, src is left
    !! empty): a new set of particles is made beside the old and takes its place only
    !! once all of it could be allocated.
    subroutine particles_move(src, dst)
        type(particles_type), intent(inout) :: src, dst
        call move_alloc(src%pos, dst%pos); call move_alloc(src%vel, dst%vel)
        call move_alloc(src%omega, dst%omega); call move_alloc(src%force, dst%force)
        call move_alloc(src%torque, dst%torque); call move_alloc(src%pos0, dst%pos0)
        call move_alloc(src%radius, dst%radius); call move_alloc(src%mass, dst%mass)
        call move_alloc(src%inertia, dst%inertia); call move_alloc(src%mat, dst%mat)
        call move_alloc(src%id, dst%id); call move_alloc(src%uidx, dst%uidx)
        call move_alloc(src%fixed, dst%fixed)
        dst%n = src%n
        dst%cap = src%cap
        src%n = 0
        src%cap = 0
    end subroutine particles_move

    !> Bytes held by the particle attributes (halo slots included).
    pure function particles_bytes(p) result(b)
        type(particles_type), intent(in) :: p
        integer(8) :: b
        b = int(max(p%cap, p%n), 8) * (18_8 * 8 + 3_8 * 8 + 4 + 4 + 4 + 1)
    end function particles_bytes
    !> The bounding box lo(3), hi(3) [m] of the positions of particles 1..n (for n = 0,
    !! as minval/maxval of nothing: +huge and -huge).
    pure subroutine particles_bounds(p, lo, hi)
        type(particles_type), intent(in) :: p
        real(dp), intent(out) :: lo(3), hi(3)
        integer :: k
        do k = 1, 3
            lo(k) = minval(p%pos(k, 1:p%n))
            hi(k) = maxval(p%pos(k, 1:p%n))
        end do
    end subroutine particles_bounds

end module hidem_particles
