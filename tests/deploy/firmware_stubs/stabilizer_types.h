/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware. */
#ifndef STUB_STABILIZER_TYPES_H
#define STUB_STABILIZER_TYPES_H
#include <stdbool.h>
#include <stdint.h>
typedef enum mode_e { modeDisable = 0, modeAbs, modeVelocity } stab_mode_t;
typedef struct { uint32_t timestamp; float roll; float pitch; float yaw; } attitude_t;
typedef struct { uint32_t timestamp; float x; float y; float z; } point_t;
typedef struct { uint32_t timestamp; float x; float y; float z; } velocity_t;
typedef struct { uint32_t timestamp; float x; float y; float z; } acc_t;
typedef struct setpoint_s {
  uint32_t timestamp;
  attitude_t attitude;
  attitude_t attitudeRate;
  float thrust;
  point_t position;
  velocity_t velocity;
  acc_t acceleration;
  bool velocity_body;
  struct {
    stab_mode_t x;
    stab_mode_t y;
    stab_mode_t z;
    stab_mode_t roll;
    stab_mode_t pitch;
    stab_mode_t yaw;
    stab_mode_t quat;
  } mode;
} setpoint_t;
#endif
