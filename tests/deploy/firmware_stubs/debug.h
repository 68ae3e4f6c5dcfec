/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware.
 * As in the firmware's debug.h, the DEBUG_MODULE prefix is decided when this
 * header is included: a module that defines it afterwards prints without it. */
#ifndef STUB_DEBUG_H
#define STUB_DEBUG_H
#ifdef DEBUG_MODULE
#define DEBUG_FMT(fmt) DEBUG_MODULE ": " fmt
#else
#define DEBUG_FMT(fmt) fmt
#endif
int consolePrintf(const char *fmt, ...);
#define DEBUG_PRINT(fmt, ...) consolePrintf(DEBUG_FMT(fmt), __VA_ARGS__)
#endif
