!> Checks that a written file reached the disk whole, with the operating system's reason
!! when it did not. gfortran's buffered writes can lose an error (a full disk) between a
!! write statement and the close, so the file's size is compared with the bytes written.
module hidem_files
    use, intrinsic :: iso_c_binding, only: c_int, c_ptr, c_char, c_f_pointer
    use hidem_kinds, only: i8
    implicit none
    private

    public :: files_clear_errno, files_check_size, files_os_reason, files_close_checked

    interface
        function c_errno() bind(c, name='hidem_errno') result(e)
            import :: c_int
            integer(c_int) :: e
        end function c_errno
        subroutine c_errno_clear() bind(c, name='hidem_errno_clear')
        end subroutine c_errno_clear
        function c_strerror(e) bind(c, name='strerror') result(p)
            import :: c_int, c_ptr
            integer(c_int), value :: e
            type(c_ptr) :: p
        end function c_strerror
    end interface

contains

    !> Reset errno before a file is written, so that a later reason is that file's.
    subroutine files_clear_errno()
        call c_errno_clear()
    end subroutine files_clear_errno

    !> The operating system's text for errno (e.g. "No space left on device"), or
    !! "unknown reason" when errno is 0.
    function files_os_reason() result(text)
        character(len=:), allocatable :: text
        integer(c_int) :: e
        character(kind=c_char), pointer :: s(:)
        integer :: k
        e = c_errno()
        if (e == 0) then
            text = 'unknown reason'
            return
        end if
        call c_f_pointer(c_strerror(e), s, [256])
        text = ''
        do k = 1, 256
            if (s(k) == achar(0)) exit
            text = text // s(k)
        end do
    end function files_os_reason

    !> ios = 0 when the file at path holds nbytes bytes; otherwise ios = 1 and msg says
    !! how much reached the disk and why not more.
    subroutine files_check_size(path, nbytes, ios, msg)
        character(len=*), intent(in) :: path
        integer(i8), intent(in) :: nbytes
        integer, intent(out) :: ios
        character(len=*), intent(inout) :: msg
        integer(i8) :: sz
        character(len=24) :: a, b
        inquire(file=path, size=sz)
        ios = 0
        if (sz == nbytes) return
        ios = 1
        write(a, '(i0)') max(sz, 0_i8)
        write(b, '(i0)') nbytes
        msg = files_os_reason() // ' (' // trim(a) // ' of ' // trim(b) // &
            ' bytes reached the file)'
    end subroutine files_check_size

    !> Close unit u, written to the file at path, checking what a full disk can lose: a
    !! write's error shows at the flush of the last buffer, at the close, or only in the
    !! file's size (gfortran may drop the error of a buffered write). ios /= 0 on entry
    !! (an earlier write failed) is kept; the unit is closed in every case, and ios /= 0
    !! on return comes with msg.
    subroutine files_close_checked(u, path, ios, msg)
        integer, intent(in) :: u
        character(len=*), intent(in) :: path
        integer, intent(inout) :: ios
        character(len=*), intent(inout) :: msg
        integer(i8) :: nbytes
        integer :: ignored
        if (ios == 0) inquire(unit=u, pos=nbytes)
        if (ios == 0) flush(u, iostat=ios, iomsg=msg)
        if (ios /= 0) then
            close(u, iostat=ignored)
            return
        end if
        close(u, iostat=ios, iomsg=msg)
        if (ios == 0) call files_check_size(path, nbytes - 1, ios, msg)
    end subroutine files_close_checked
end module hidem_files
