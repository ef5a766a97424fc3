/*
 * notify.h — the daemon's messages to systemd (sd_notify protocol, Type=notify units).
 *
 * src/daemon/notify.c speaks the protocol itself (no libsystemd: see there). Outside
 * systemd (no NOTIFY_SOCKET in the environment) every call is a harmless no-op that
 * returns EC_ENOTFOUND, so the daemon runs the same from a shell.
 *
 * Protocol used: READY=1 once (with a STATUS= line), STATUS= whenever the state a
 * human should see changes, WATCHDOG=1 from the healthy loop every half watchdog
 * period, RELOADING=1 ... READY=1 around a SIGHUP reload, STOPPING=1 on SIGTERM.
 * The environment is left in place (children started by the daemon would inherit it,
 * but endocald starts none).
 */
#ifndef ENDOCAL_NOTIFY_H
#define ENDOCAL_NOTIFY_H

#include <stdint.h>

/* Each returns EC_OK (sent), EC_ENOTFOUND (not started by systemd: NOTIFY_SOCKET
 * unset), EC_EARG (NULL status) or EC_ESYS (the datagram could not be sent; errno
 * set). status is one line for `systemctl status` (newlines are replaced by blanks;
 * at most 200 bytes are sent). */
int notify_ready(const char *status);
int notify_status(const char *status);
int notify_watchdog(void);
int notify_reloading(void);
int notify_stopping(const char *status);

/* How often WATCHDOG=1 must be sent: half of WATCHDOG_USEC, in ns, when systemd asked
 * for a watchdog for this process (WATCHDOG_PID unset or ours); 0 when not. */
int64_t notify_watchdog_period_ns(void);

#endif
