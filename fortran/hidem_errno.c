/* errno for the Fortran core (hidem_files.f90): cleared before a file is written, read
 * when the file did not reach the disk whole. errno is a macro of the C library (a
 * function call behind it on every platform), so Fortran reaches it through these two.
 */
#include <errno.h>

int hidem_errno(void)
{
    return errno;
}

void hidem_errno_clear(void)
{
    errno = 0;
}
