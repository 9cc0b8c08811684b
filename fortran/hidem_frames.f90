!> The live view's frames (hidem.view): the particles' positions in single precision
!! and a colour field through a 256-entry colour table, gathered in one pass for any
!! selection and order of particles (the view's decimation and radius classes). Only
!! the view calls it; a run without the view never does.
module hidem_frames
    use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
    use, intrinsic :: iso_fortran_env, only: real32
    use hidem_kinds, only: dp, i1, i4
    implicit none
    private

    public :: frame_encode

contains

    !> pts(:, k) = pos(:, order(k)) in single precision, and rgb(:, k) the colour of
    !! field(:, order(k)): its length when it has 3 rows, its value when 1, mapped
    !! linearly from lohi(1)..lohi(2) onto the table's 256 entries (the lowest entry for
    !! a non-finite value, the middle one when lohi(2) <= lohi(1)). With auto the limits
    !! are the finite minimum and maximum of the selection and are returned in lohi.
    subroutine frame_encode(pos, field, order, lut, auto, lohi, pts, rgb)
        real(dp), intent(in) :: pos(:, :), field(:, :)
        integer(i4), intent(in) :: order(:)
        integer(i1), intent(in) :: lut(3, 0:255)
        logical, intent(in) :: auto
        real(dp), intent(inout) :: lohi(2)
        real(real32), intent(out) :: pts(3, size(order))
        integer(i1), intent(out) :: rgb(3, size(order))
        real(dp), allocatable :: s(:)
        real(dp) :: lo, hi, scale, q
        integer(i4) :: k, i, c
        allocate(s(size(order)))
        lo = huge(1.0_dp)
        hi = -huge(1.0_dp)
        do k = 1, size(order)
            i = order(k)
            pts(:, k) = real(pos(:, i), real32)
            if (size(field, 1) == 3) then
                s(k) = sqrt(field(1, i)**2 + field(2, i)**2 + field(3, i)**2)
            else
                s(k) = field(1, i)
            end if
            if (ieee_is_finite(s(k))) then
                lo = min(lo, s(k))
                hi = max(hi, s(k))
            end if
        end do
        if (auto) then
            if (lo > hi) then            ! nothing finite
                lo = 0.0_dp
                hi = 1.0_dp
            end if
            lohi = [lo, hi]
        end if
        lo = lohi(1)
        hi = lohi(2)
        scale = 0.0_dp
        if (hi > lo) scale = 255.0_dp / (hi - lo)
        do k = 1, size(order)
            if (.not. ieee_is_finite(s(k))) then
                c = 0
            else if (scale > 0.0_dp) then
                q = min(max((s(k) - lo) * scale, 0.0_dp), 255.0_dp)
                c = int(q, i4)
            else
                c = 127
            end if
            rgb(:, k) = lut(:, c)
        end do
    end subroutine frame_encode
end module hidem_frames
