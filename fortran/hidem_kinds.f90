!> Kinds and physical constants shared by every hidem module.
module hidem_kinds
    use, intrinsic :: iso_fortran_env, only: real64, int32, int64, int8
    implicit none
    private

    public :: dp, i4, i8, i1, pi, huge_dp

    integer, parameter :: dp = real64   !< working precision of every real
    integer, parameter :: i4 = int32    !< default integer for indices
    integer, parameter :: i8 = int64    !< counters that can pass 2**31
    integer, parameter :: i1 = int8     !< small flags

    real(dp), parameter :: pi = 3.14159265358979323846264338327950288_dp
    real(dp), parameter :: huge_dp = huge(1.0_dp)
end module hidem_kinds
