/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware. */
#ifndef STUB_COMMANDER_H
#define STUB_COMMANDER_H
#include "stabilizer_types.h"
void commanderSetSetpoint(setpoint_t *setpoint, int priority);
void commanderRelaxPriority(void);
#endif
