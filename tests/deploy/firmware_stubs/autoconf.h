/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware. */
/* The firmware generates autoconf.h from its Kconfig (CONFIG_* macros); the tests
 * set the ones they exercise with -D (CONFIG_MOTORS_REQUIRE_ARMING). */
#ifndef STUB_AUTOCONF_H
#define STUB_AUTOCONF_H
#endif
