!> Error status returned by every library routine (library code never stops the process).
module hidem_errors
    implicit none
    private

    public :: error_type, raise, clear_error
    public :: err_ok, err_input, err_unstable, err_memory, err_io, err_state
    public :: errmsg_len

    integer, parameter :: errmsg_len = 1024

    !> Status codes; the message says what, where and why.
    integer, parameter :: err_ok = 0        !< no error
    integer, parameter :: err_input = 1     !< invalid input, nothing was changed
    integer, parameter :: err_unstable = 2  !< the run diverged (non-finite or excessive overlap)
    integer, parameter :: err_memory = 3    !< an allocation failed or would exceed the budget
    integer, parameter :: err_io = 4        !< a file could not be read or written
    integer, parameter :: err_state = 5     !< a call that does not fit the current state

    type :: error_type
        integer :: code = err_ok
        character(len=errmsg_len) :: msg = ''
    end type error_type

contains

    !> Record an error; the first error wins so the root cause is kept.
    subroutine raise(err, code, msg)
        type(error_type), intent(inout) :: err
        integer, intent(in) :: code
        character(len=*), intent(in) :: msg
        if (err%code /= err_ok) return
        err%code = code
        err%msg = msg
    end subroutine raise

    !> Reset the status to no error.
    subroutine clear_error(err)
        type(error_type), intent(inout) :: err
        err%code = err_ok
        err%msg = ''
    end subroutine clear_error
end module hidem_errors
