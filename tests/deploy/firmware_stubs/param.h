/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware. */
#ifndef STUB_PARAM_H
#define STUB_PARAM_H
#define PARAM_UINT8 0x08
#define PARAM_FLOAT 0x06
#define PARAM_RONLY 0x40
/* as in log.h: a plain global table (stub_param_GROUP) instead of the firmware's
   linker section, so that the fake firmware of the tests can set parameters */
struct stub_param_entry { int type; const char *name; void *address; };
#define PARAM_GROUP_START(NAME) \
  const struct stub_param_entry stub_param_##NAME[] = { \
    {0, #NAME, 0},
#define PARAM_ADD(TYPE, NAME, ADDRESS) {TYPE, #NAME, (void *)(ADDRESS)},
#define PARAM_GROUP_STOP(NAME) {0, 0, 0} };
#endif
