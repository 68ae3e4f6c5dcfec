/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware. */
#ifndef STUB_LOG_H
#define STUB_LOG_H
#include <stdint.h>
typedef uint16_t logVarId_t;
logVarId_t logGetVarId(const char *group, const char *name);
float logGetFloat(logVarId_t varid);
#define LOG_UINT8 1
#define LOG_UINT16 2
#define LOG_FLOAT 7
/* the firmware's macros build a table in a linker section; this one keeps the
   names and addresses in a plain global table (stub_log_GROUP) that the fake
   firmware of the tests can read */
struct stub_log_entry { int type; const char *name; void *address; };
#define LOG_GROUP_START(NAME) \
  const struct stub_log_entry stub_log_##NAME[] = { \
    {0, #NAME, 0},
#define LOG_ADD(TYPE, NAME, ADDRESS) {TYPE, #NAME, (void *)(ADDRESS)},
#define LOG_GROUP_STOP(NAME) {0, 0, 0} };
#endif
