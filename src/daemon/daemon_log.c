/*
 * daemon_log.c — endocald's log lines and the log thread (daemon.h, "Logging never
 * blocks the loop"): daemon_log writes one line with one write(2) to fd 2, which
 * daemon_log_start has replaced by a non-blocking pipe that a normal-priority thread
 * copies to the original stderr.
 */
#include "daemon_internal.h"

#include <errno.h>
#include <fcntl.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

void daemon_log(struct daemon *d, const char *fmt, ...)
{
	if (d->opt.quiet)
		return;
	char line[768];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(line, sizeof line, fmt, ap);
	va_end(ap);
	/* one write per line: journald gets whole lines even from several threads; fd 2 is
	 * the non-blocking log pipe (daemon.h), and a line shorter than PIPE_BUF goes in
	 * whole or not at all */
	size_t n = strlen(line);
	if (n + 1 < sizeof line) {
		line[n++] = '\n';
	}
	ssize_t w = write(STDERR_FILENO, line, n);
	if (w < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
		d->count.log_dropped++;
		return;
	}
	if (w == (ssize_t)n && d->count.log_dropped > d->log_dropped_reported) {
		int k = snprintf(line, sizeof line, "endocald: %llu log lines dropped (stderr was not draining)\n",
				 (unsigned long long)(d->count.log_dropped - d->log_dropped_reported));
		if (k > 0 && write(STDERR_FILENO, line, (size_t)k) == k)
			d->log_dropped_reported = d->count.log_dropped;
	}
}

/* The log thread: copies the log pipe to the original stderr, blocking as long as
 * that takes; ends at the pipe's end of file (daemon_fini) or a write error. */
static void *log_main(void *arg)
{
	struct daemon *d = arg;
	char buf[4096];
	for (;;) {
		ssize_t n = read(d->log_rd_fd, buf, sizeof buf);
		if (n < 0 && errno == EINTR)
			continue;
		if (n <= 0)
			break;
		for (ssize_t off = 0; off < n;) {
			ssize_t w = write(d->log_real_fd, buf + off, (size_t)(n - off));
			if (w < 0 && errno == EINTR)
				continue;
			if (w <= 0)
				goto out;
			off += w;
		}
	}
out:
	atomic_store(&d->log_thread_done, 1);
	return NULL;
}

/* Puts the log pipe in place of fd 2 (daemon.h). Not fatal: on failure the lines go
 * to stderr directly, as before, and the reason is logged. */
void daemon_log_start(struct daemon *d)
{
	int p[2] = {-1, -1}, saved_errno;
	const char *step = "dup(2)";
	d->log_real_fd = fcntl(STDERR_FILENO, F_DUPFD_CLOEXEC, 3);
	if (d->log_real_fd < 0)
		goto fail;
	step = "pipe2";
	if (pipe2(p, O_CLOEXEC) != 0)
		goto fail;
	(void)fcntl(p[1], F_SETPIPE_SZ, DAEMON_LOG_PIPE_BYTES);   /* the default 64 KiB otherwise */
	step = "O_NONBLOCK";
	if (fcntl(p[1], F_SETFL, O_NONBLOCK) != 0)
		goto fail;
	d->log_rd_fd = p[0];
	atomic_store(&d->log_thread_done, 0);
	step = "pthread_create";
	int e = pthread_create(&d->log_thread, NULL, log_main, d);
	if (e != 0) {
		errno = e;
		goto fail;
	}
	step = "dup2";
	if (dup2(p[1], STDERR_FILENO) != STDERR_FILENO) {
		/* the thread waits for a write end that is about to go: it sees end of file */
		int saved = errno;
		close(p[1]);
		pthread_join(d->log_thread, NULL);
		close(p[0]);
		close(d->log_real_fd);
		d->log_rd_fd = d->log_real_fd = -1;
		errno = saved;
		goto fail_logged;
	}
	close(p[1]);
	return;
fail:
	saved_errno = errno;   /* the closes below must not replace the reason */
	if (p[0] >= 0)
		close(p[0]);
	if (p[1] >= 0)
		close(p[1]);
	if (d->log_real_fd >= 0)
		close(d->log_real_fd);
	d->log_rd_fd = d->log_real_fd = -1;
	errno = saved_errno;
fail_logged:
	daemon_log(d, "endocald: log pipe not set up (%s: %s): log lines are written to stderr directly and may block",
	      step, strerror(errno));
}

/* Puts the original stderr back; the pipe's write end closes with it, so the thread
 * copies what is left and ends. A thread still blocked after DAEMON_LOG_FLUSH_MS (a
 * stalled journald) is left behind, detached, with its two fds. */
void daemon_log_stop(struct daemon *d)
{
	if (d->log_rd_fd < 0)
		return;
	if (dup2(d->log_real_fd, STDERR_FILENO) != STDERR_FILENO)
		return;   /* the pipe stays: lines still do not block */
	for (int i = 0; i < DAEMON_LOG_FLUSH_MS && !atomic_load(&d->log_thread_done); i++) {
		struct timespec ms = {0, 1000000};
		nanosleep(&ms, NULL);
	}
	if (atomic_load(&d->log_thread_done)) {
		pthread_join(d->log_thread, NULL);
		close(d->log_rd_fd);
		close(d->log_real_fd);
	} else {
		pthread_detach(d->log_thread);
	}
	d->log_rd_fd = d->log_real_fd = -1;
}
