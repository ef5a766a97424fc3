/*
 * endocal track — runs the Polaris driver against a tracker (or polaris-sim) and prints
 * one CSV line per tool per frame:
 *   frame,t_mono_s,tool,status,qw,qx,qy,qz,x,y,z,rms
 * frame is the device frame number, t_mono_s the frame's CLOCK_MONOTONIC time from the
 * driver's frame-number map (s), tool the index of its --rom, then the wired (active)
 * tools the device describes itself, in handle order (-1: not ours), status
 * valid|missing|disabled, the pose T_tracker_from_tool (quaternion w first, mm) and the
 * marker fit rms (mm). A tool that is not valid (missing, which is also how the tracker
 * reports one out of its volume, or disabled) has these eight columns empty: there is no
 * pose, and a placeholder number could be taken for one. State changes and faults go to stderr; the driver's counters go
 * to stderr at the end (and to --counters FILE as key=value). This is the first thing
 * to run when wiring a cart (docs/tracker.md).
 */
#include <errno.h>
#include <getopt.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "endocal/ec.h"
#include "endocal/ndi_driver.h"

static volatile sig_atomic_t track_stop;

static void on_stop(int sig)
{
	(void)sig;
	track_stop = 1;
}

static void log_stderr(void *ctx, const char *msg)
{
	if (!*(int *)ctx)
		fprintf(stderr, "track: %s\n", msg);
}

static void track_usage(FILE *f)
{
	fprintf(f,
		"usage: endocal track --port PATH|HOST[:PORT] [--transport serialport|tty|tcp] [--baud N]\n"
		"                     [--rom FILE]... [--tx|--bx] [--frames N] [--duration S]\n"
		"  --transport tcp: --port HOST[:PORT] (Polaris Vega/Lyra, port 8765 by default)\n"
		"  --break-pid PID | --break-pidfile FILE   tty transport: SIGUSR1 as the break (polaris-sim)\n"
		"  --reply-timeout-ms MS  --long-timeout-ms MS  --reset-timeout-ms MS  --break-ms MS\n"
		"  --connect-timeout-ms MS  --backoff-ms MIN[:MAX]  --retries N  --counters FILE  --timing\n"
		"  --quiet\n"
		"prints frame,t_mono_s,tool,status,qw,qx,qy,qz,x,y,z,rms (mm); --timing appends\n"
		"t_arrival_s,t_pop_ns (when the reply's last byte was read, when the frame was popped)\n");
}

static int parse_long(const char *s, long lo, long hi, long *out)
{
	char *e;
	errno = 0;
	long v = strtol(s, &e, 10);
	if (e == s || *e || errno || v < lo || v > hi)
		return -1;
	*out = v;
	return 0;
}

static void print_counters(FILE *f, const struct ndi_driver_counters *c, const char *sep, const char *end)
{
#define C(name) fprintf(f, "%s=%llu%s", #name, (unsigned long long)c->name, sep)
	C(frames); C(frames_lost); C(frames_lost_stalled); C(frames_repeated); C(frames_overrun); C(crc_errors); C(format_errors);
	C(garbage_bytes); C(device_errors); C(timeouts); C(truncated); C(retries); C(breaks); C(resets); C(reconnects);
	C(port_lost); C(open_failures); C(setups); C(too_much_ir); C(tools_missing); C(bytes_in);
	C(bytes_out); C(late_replies); C(requests_written_off); C(frames_lost_down);
#undef C
	fputs(end, f);
}

static const char *status_word(uint8_t s)
{
	return s == NDI_HANDLE_VALID ? "valid" : s == NDI_HANDLE_MISSING ? "missing" : "disabled";
}

static const char *opt_name(const struct option *o, int val)
{
	for (; o->name; o++)
		if (o->val == val)
			return o->name;
	return "?";
}

static int cmd_track(int argc, char **argv)
{
	static struct ndi_driver drv;
	struct ndi_driver_config cfg;
	memset(&cfg, 0, sizeof cfg);
	long frames_wanted = 0, v;
	double duration = 0;
	const char *counters_path = NULL, *pidfile = NULL;
	int quiet = 0, timing = 0;
	enum { O_PORT = 256, O_TRANSPORT, O_BAUD, O_ROM, O_TX, O_BX, O_FRAMES, O_DUR, O_BPID, O_BPIDF, O_RTO,
	       O_LTO, O_RSTO, O_BRK, O_BACK, O_RETR, O_CNT, O_TIMING, O_QUIET, O_CTO, O_HELP };
	static const struct option opts[] = {
		{"port", 1, 0, O_PORT},        {"transport", 1, 0, O_TRANSPORT}, {"baud", 1, 0, O_BAUD},
		{"rom", 1, 0, O_ROM},          {"tx", 0, 0, O_TX},               {"bx", 0, 0, O_BX},
		{"frames", 1, 0, O_FRAMES},    {"duration", 1, 0, O_DUR},        {"break-pid", 1, 0, O_BPID},
		{"break-pidfile", 1, 0, O_BPIDF}, {"reply-timeout-ms", 1, 0, O_RTO}, {"long-timeout-ms", 1, 0, O_LTO},
		{"reset-timeout-ms", 1, 0, O_RSTO}, {"break-ms", 1, 0, O_BRK},  {"backoff-ms", 1, 0, O_BACK},
		{"retries", 1, 0, O_RETR},     {"counters", 1, 0, O_CNT},        {"timing", 0, 0, O_TIMING},
		{"quiet", 0, 0, O_QUIET},      {"help", 0, 0, O_HELP},           {"connect-timeout-ms", 1, 0, O_CTO},
		{0, 0, 0, 0},
	};
	optind = 1;
	int c;
	while ((c = getopt_long(argc, argv, "", opts, NULL)) != -1) {
		int bad = 0;
		switch (c) {
		case O_PORT: cfg.port = optarg; break;
		case O_TRANSPORT:
			cfg.transport = serial_ops_by_name(optarg);
			bad = !cfg.transport;
			break;
		case O_BAUD: bad = parse_long(optarg, 1, 4000000, &v); cfg.baud = v; break;
		case O_ROM:
			if (cfg.n_roms == NDI_MAX_TOOLS) {
				fprintf(stderr, "track: at most %d --rom\n", NDI_MAX_TOOLS);
				return 2;
			}
			cfg.rom_path[cfg.n_roms++] = optarg;
			break;
		case O_TX: cfg.mode = NDI_TRACK_TX; break;
		case O_BX: cfg.mode = NDI_TRACK_BX; break;
		case O_FRAMES: bad = parse_long(optarg, 1, 1L << 40, &frames_wanted); break;
		case O_DUR: if (cli_double("track", "--duration", optarg, 1e-3, 1e9, &duration)) return 2; break;
		case O_BPID: bad = parse_long(optarg, 1, 1L << 30, &v); cfg.break_pid = (int)v; break;
		case O_BPIDF: pidfile = optarg; break;
		case O_RTO: bad = parse_long(optarg, 1, 600000, &v); cfg.reply_timeout_ms = (int)v; break;
		case O_LTO: bad = parse_long(optarg, 1, 600000, &v); cfg.long_timeout_ms = (int)v; break;
		case O_RSTO: bad = parse_long(optarg, 1, 600000, &v); cfg.reset_timeout_ms = (int)v; break;
		case O_CTO: bad = parse_long(optarg, 1, 600000, &v); cfg.connect_timeout_ms = (int)v; break;
		case O_BRK: bad = parse_long(optarg, 1, 10000, &v); cfg.break_ms = (int)v; break;
		case O_RETR: bad = parse_long(optarg, 0, 100, &v); cfg.retries = (int)v; break;
		case O_BACK: {
			char *e;
			long lo = strtol(optarg, &e, 10), hi = lo * 16;
			if (*e == ':')
				hi = strtol(e + 1, &e, 10);
			bad = *e || lo < 1 || hi < lo;
			cfg.backoff_min_ms = (int)lo;
			cfg.backoff_max_ms = (int)hi;
			break;
		}
		case O_CNT: counters_path = optarg; break;
		case O_TIMING: timing = 1; break;
		case O_QUIET: quiet = 1; break;
		case O_HELP: track_usage(stdout); return 0;
		default: track_usage(stderr); return 2;
		}
		if (bad) {
			fprintf(stderr, "track: bad value '%s' for --%s\n", optarg, opt_name(opts, c));
			return 2;
		}
	}
	if (optind < argc || !cfg.port) {
		fprintf(stderr, "track: %s\n", cfg.port ? "unexpected argument" : "--port is required");
		track_usage(stderr);
		return 2;
	}
	if (pidfile) {
		FILE *f = fopen(pidfile, "r");
		int pid = 0;
		if (!f || fscanf(f, "%d", &pid) != 1 || pid <= 0) {
			fprintf(stderr, "track: --break-pidfile %s: no pid in it\n", pidfile);
			if (f)
				fclose(f);
			return 2;
		}
		fclose(f);
		cfg.break_pid = pid;
	}
	cfg.log = log_stderr;
	cfg.log_ctx = &quiet;
	int rc = ndi_driver_init(&drv, &cfg);
	if (rc != EC_OK) {
		fprintf(stderr, "track: %s\n", ndi_driver_last_error(&drv));
		return rc == EC_EARG ? 2 : 1;
	}
	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_stop;
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);

	int64_t t0 = ndi_driver_now_ns();
	ndi_driver_start(&drv, t0);
	printf("frame,t_mono_s,tool,status,qw,qx,qy,qz,x,y,z,rms%s\n", timing ? ",t_arrival_s,t_pop_ns" : "");
	long got = 0;
	int status = 0;
	enum ndi_driver_state last_state = ndi_driver_state(&drv);
	while (!track_stop && (frames_wanted == 0 || got < frames_wanted)) {
		int64_t now = ndi_driver_now_ns();
		if (duration > 0 && (double)(now - t0) / 1e9 >= duration)
			break;
		int64_t dl = ndi_driver_deadline_ns(&drv);
		int timeout = 100;
		if (dl != INT64_MAX) {
			int64_t ms = (dl - now + 999999) / 1000000;
			timeout = ms < 0 ? 0 : ms < 100 ? (int)ms : 100;
		}
		struct pollfd p = {ndi_driver_fd(&drv), ndi_driver_events(&drv), 0};
		int n = poll(&p, p.fd >= 0 ? 1 : 0, timeout);
		if (n < 0 && errno != EINTR) {
			perror("track: poll");
			status = 1;
			break;
		}
		ndi_driver_process(&drv, n > 0 ? p.revents : 0, ndi_driver_now_ns());
		struct ndi_frame f;
		while (ndi_driver_next_frame(&drv, &f) == EC_OK) {
			int64_t t_pop = timing ? ndi_driver_now_ns() : 0;
			for (uint32_t i = 0; i < f.n_tools; i++) {
				const struct ndi_tool_sample *s = &f.tool[i];
				const struct ec_pose *T = &s->T_tracker_from_tool;
				printf("%u,%.6f,%d,%s", f.frame, (double)f.t_frame_ns / 1e9, s->tool, status_word(s->status));
				/* the driver's identity placeholder is not a pose: no number is printed for it */
				if (s->status == NDI_HANDLE_VALID)
					printf(",%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g", T->q.w, T->q.x, T->q.y, T->q.z,
					       T->t.x, T->t.y, T->t.z, s->rms_mm);
				else
					fputs(",,,,,,,,", stdout);
				if (timing)
					printf(",%.9f,%lld", (double)f.t_arrival_ns / 1e9, (long long)t_pop);
				putchar('\n');
			}
			got++;
			if (frames_wanted && got >= frames_wanted)
				break;
		}
		last_state = ndi_driver_state(&drv);
	}
	uint32_t n_tools = ndi_driver_n_tools(&drv);
	struct ndi_tool_info tinfo[NDI_MAX_TOOLS];
	for (uint32_t i = 0; i < n_tools; i++)
		ndi_driver_tool_info(&drv, i, &tinfo[i]);
	long baud_final = ndi_driver_baud(&drv);
	enum ndi_track_mode mode_final = ndi_driver_track_mode(&drv);
	ndi_driver_stop(&drv);
	fflush(stdout);
	const struct ndi_driver_counters *cnt = ndi_driver_counters(&drv);
	if (!quiet) {
		fprintf(stderr, "track: ");
		print_counters(stderr, cnt, " ", "\n");
	}
	if (counters_path) {
		FILE *f = fopen(counters_path, "w");
		if (!f) {
			fprintf(stderr, "track: --counters %s: %s\n", counters_path, strerror(errno));
			status = 1;
		} else {
			print_counters(f, cnt, "\n", "");
			fprintf(f, "baud_final=%ld\nstate_final=%s\nframes_printed=%ld\nmode=%s\n", baud_final,
				ndi_driver_state_name(last_state), got,
				mode_final == NDI_TRACK_TX ? "TX" : mode_final == NDI_TRACK_BX ? "BX" : "none");
			/* the tools of the last set-up: ROM files, then wired tools with port and serial */
			fprintf(f, "tools=%u\n", (unsigned)n_tools);
			for (uint32_t i = 0; i < n_tools; i++) {
				const struct ndi_tool_info *ti = &tinfo[i];
				if (ti->wired)
					fprintf(f, "tool%u=wired handle=%02X port=%s serial=%s\n", (unsigned)i, ti->handle,
						ti->port[0] ? ti->port : "?", ti->serial[0] ? ti->serial : "?");
				else
					fprintf(f, "tool%u=rom handle=%02X file=%s\n", (unsigned)i, ti->handle, ti->rom_path);
			}
			fclose(f);
		}
	}
	if (frames_wanted && got < frames_wanted) {
		fprintf(stderr, "track: %ld of %ld frames (stopped: %s)\n", got, frames_wanted,
			track_stop ? "signal" : "duration elapsed");
		status = 1;
	}
	return status;
}
ENDOCAL_COMMAND(track, cmd_track, "run the Polaris driver and print tool poses as CSV");
