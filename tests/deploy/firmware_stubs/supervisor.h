/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware. */
#ifndef STUB_SUPERVISOR_H
#define STUB_SUPERVISOR_H
#include <stdbool.h>
bool supervisorRequestArming(const bool doArm);
#endif
