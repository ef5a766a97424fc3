/*
 * test_config.c — endocald.conf parsing: every value type, comments and quotes,
 * command-line overrides, every error naming file, line and key with the config left
 * as it was, the cross-key checks, the restart/live split, and the example file
 * systemd/endocald.conf parsing clean and matching the built-in defaults.
 */
#include "ec_test.h"

#include <string.h>
#include <unistd.h>

#include "endocal/config.h"
#include "endocal/ec.h"
#include "endocal/motion.h"

static struct config c, before;
static struct config_error err;

static int load(const char *text)
{
	return config_load_text(&c, text, strlen(text), "t.conf", &err);
}

static void test_values_and_syntax(void **state)
{
	(void)state;
	config_defaults(&c);
	const char *text = "# endocald test\n"
			   "\n"
			   "   serial.port = /dev/ttyS1   # the cart's UART\n"
			   "serial.baud=921600\n"
			   "serial.transport = tty\n"
			   "tracker.mode = bx\n"
			   "tool = /etc/endocal/scope.rom\n"
			   "tool = \"/etc/endocal/probe #2.rom\"\n"
			   "tracker.marker_tool = 1\n"
			   "camera.source = replay\n"
			   "camera.replay_dir = /data/rec\n"
			   "camera.format = YUYV\n"
			   "camera.width = 1280\r\n"
			   "board.size = 7x4\n"
			   "board.square_mm = 2.5e0\n"
			   "synth.seed = 0xffffffffffffffff\n"
			   "synth.epoch_ns = 123456789012\n"
			   "sync.latency_ms = -12.5\n"
			   "calib.selection = temporal\n"
			   "camera.id = \"  spaced  \"\n"
			   "camera.intrinsics = /etc/endocal/cam.yaml";   /* no final newline */
	assert_int_equal(load(text), EC_OK);
	assert_string_equal(c.serial_port, "/dev/ttyS1");
	assert_int_equal(c.serial_baud, 921600);
	assert_string_equal(c.serial_transport, "tty");
	assert_int_equal(c.tracker_mode, CONFIG_TRACK_BX);
	assert_int_equal(c.n_tools, 2);
	assert_string_equal(c.tool_rom[1], "/etc/endocal/probe #2.rom");
	assert_int_equal(c.marker_tool, 1);
	assert_int_equal(c.camera_source, CONFIG_CAMERA_REPLAY);
	assert_int_equal(c.camera_fourcc, 0x56595559u);   /* 'Y' 'U' 'Y' 'V' little-endian */
	assert_int_equal(c.camera_width, 1280);
	assert_int_equal(c.board_cols, 7);
	assert_int_equal(c.board_rows, 4);
	assert_double_equal(c.board_square_mm, 2.5, 0);
	assert_true(c.synth_seed == UINT64_MAX);
	assert_int_equal(c.synth_epoch_ns, 123456789012LL);
	assert_double_equal(c.latency_ms, -12.5, 0);
	assert_string_equal(c.calib_selection, "temporal");
	assert_string_equal(c.camera_id, "  spaced  ");
	assert_string_equal(c.intrinsics, "/etc/endocal/cam.yaml");
	assert_int_equal(config_check(&c, &err), EC_OK);

	/* format then parse again: the same config */
	static char buf[16384];
	int n = config_format(&c, buf, sizeof buf);
	assert_true(n > 0);
	before = c;
	config_defaults(&c);
	assert_int_equal(config_load_text(&c, buf, (size_t)n, "formatted", &err), EC_OK);
	assert_memory_equal(&c, &before, sizeof c);
	char tiny[32];
	assert_int_equal(config_format(&c, tiny, sizeof tiny), EC_ECAPACITY);
}

/* text must fail with rc, naming want (file:line and key), and leave c unchanged */
static void expect_error(const char *text, int rc, const char *want1, const char *want2)
{
	config_defaults(&c);
	before = c;
	int got = load(text);
	if (got != rc)
		fail_msg("'%s': want %s got %s (%s)", text, ec_name(rc), ec_name(got), err.msg);
	assert_memory_equal(&c, &before, sizeof c);
	if (want1 && !strstr(err.msg, want1))
		fail_msg("'%s' not in '%s'", want1, err.msg);
	if (want2 && !strstr(err.msg, want2))
		fail_msg("'%s' not in '%s'", want2, err.msg);
}

static void test_errors_name_file_line_key(void **state)
{
	(void)state;
	expect_error("serial.port = /dev/x\nbogus.key = 1\n", EC_EPARSE, "t.conf:2", "'bogus.key'");
	expect_error("\n\nserial.port /dev/x\n", EC_EPARSE, "t.conf:3", "key = value");
	expect_error("serial.baud = 115201\n", EC_EPARSE, "t.conf:1", "'serial.baud'");
	expect_error("serial.baud = fast\n", EC_EPARSE, "t.conf:1", "'serial.baud'");
	expect_error("camera.source = usb\n", EC_EPARSE, "'camera.source'", "v4l2, synthetic, replay");
	expect_error("serial.transport = rs232\n", EC_EPARSE, "'serial.transport'", "serialport, tty");
	expect_error("camera.width = -1\n", EC_EPARSE, "'camera.width'", NULL);
	expect_error("camera.width = 12.5\n", EC_EPARSE, "'camera.width'", NULL);
	expect_error("camera.fps = 100000\n", EC_EPARSE, "'camera.fps'", NULL);
	expect_error("sync.latency_ms = nan\n", EC_EPARSE, "'sync.latency_ms'", NULL);
	expect_error("sync.latency_ms = 1e400\n", EC_EPARSE, "'sync.latency_ms'", NULL);
	expect_error("sync.max_gap_ms = 0\n", EC_EPARSE, "'sync.max_gap_ms'", NULL);
	expect_error("board.size = 9by6\n", EC_EPARSE, "'board.size'", NULL);
	expect_error("board.size = 9x6x2\n", EC_EPARSE, "'board.size'", NULL);
	expect_error("camera.format = RGB3\n", EC_EPARSE, "'camera.format'", NULL);
	expect_error("synth.seed = -1\n", EC_EPARSE, "'synth.seed'", NULL);
	/* more motions than the VQ holds: every calibrate with the default would fail later */
	expect_error("calib.n_motions = 1025\n", EC_EPARSE, "'calib.n_motions'", "1024");
	expect_error("state_dir = /a\nstate_dir = /b\n", EC_EPARSE, "t.conf:2", "twice");
	expect_error("camera.id = \"open\n", EC_EPARSE, "'camera.id'", "quote");
	expect_error("camera.id = \"a\" b\n", EC_EPARSE, "'camera.id'", NULL);
	char longv[400];
	memset(longv, 'a', sizeof longv);
	memcpy(longv, "camera.id = ", 12);
	longv[sizeof longv - 2] = '\n';
	longv[sizeof longv - 1] = 0;
	expect_error(longv, EC_EPARSE, "'camera.id'", "longer");
	static char huge[CONFIG_MAX_LINE + 20];
	memset(huge, '#', sizeof huge - 1);
	huge[sizeof huge - 1] = 0;
	expect_error(huge, EC_EPARSE, "t.conf:1", "longer");
	static char tools[2048];
	tools[0] = 0;
	for (int i = 0; i <= CONFIG_MAX_TOOLS; i++)
		strcat(tools, "tool = /x.rom\n");
	expect_error(tools, EC_ECAPACITY, "t.conf:9", "'tool'");
	/* an error after good lines: nothing of the file applies */
	expect_error("serial.port = /dev/changed\ncamera.fps = x\n", EC_EPARSE, "t.conf:2", NULL);
}

static void test_overrides(void **state)
{
	(void)state;
	config_defaults(&c);
	assert_int_equal(load("tool = /a.rom\nserial.port = /dev/ttyS0\n"), EC_OK);
	assert_int_equal(config_set_arg(&c, "serial.port=/dev/pts/7", &err), EC_OK);
	assert_string_equal(c.serial_port, "/dev/pts/7");
	assert_int_equal(config_set_arg(&c, " sync.latency_ms = 3 ", &err), EC_OK);
	assert_double_equal(c.latency_ms, 3, 0);
	assert_int_equal(config_set_arg(&c, "tool=", &err), EC_OK);   /* clears */
	assert_int_equal(c.n_tools, 0);
	assert_int_equal(config_set_arg(&c, "tool=/b.rom", &err), EC_OK);
	assert_int_equal(c.n_tools, 1);
	before = c;
	assert_int_equal(config_set_arg(&c, "serial.port", &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "command line"));
	assert_int_equal(config_set_arg(&c, "nope=1", &err), EC_ENOTFOUND);
	assert_non_null(strstr(err.msg, "'nope'"));
	assert_int_equal(config_set(&c, "camera.fps", "-3", NULL, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "command line: key 'camera.fps'"));
	assert_memory_equal(&c, &before, sizeof c);
	assert_int_equal(config_set(NULL, "a", "b", NULL, &err), EC_EARG);
	assert_int_equal(config_set_arg(&c, NULL, &err), EC_EARG);
	/* the collection's capacity: up to what a calibration takes */
	config_defaults(&c);
	assert_int_equal(c.collect_max_pairs, EC_MAX_FRAMES);
	assert_int_equal(config_set_arg(&c, "collect.max_pairs=300", &err), EC_OK);
	assert_int_equal(c.collect_max_pairs, 300);
	assert_int_equal(config_set_arg(&c, "collect.max_pairs=4097", &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'collect.max_pairs'"));
	assert_int_equal(config_set_arg(&c, "collect.max_pairs=2", &err), EC_EPARSE);
	assert_int_equal(c.collect_max_pairs, 300);
	/* the file's first tool line replaces tools set before it */
	config_defaults(&c);
	assert_int_equal(config_set_arg(&c, "tool=/early.rom", &err), EC_OK);
	assert_int_equal(load("tool = /file.rom\n"), EC_OK);
	assert_int_equal(c.n_tools, 1);
	assert_string_equal(c.tool_rom[0], "/file.rom");
}

static void test_cross_checks(void **state)
{
	(void)state;
	config_defaults(&c);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);   /* no tool */
	assert_non_null(strstr(err.msg, "'tool'"));
	assert_int_equal(load("tool = /a.rom\n"), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);   /* v4l2 without intrinsics */
	assert_non_null(strstr(err.msg, "'camera.intrinsics'"));
	assert_int_equal(config_set_arg(&c, "camera.source=synthetic", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "tracker.marker_tool=1", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'tracker.marker_tool'"));
	assert_int_equal(config_set_arg(&c, "tracker.marker_tool=0", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "board.size=8x6", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'board.size'"));
	assert_int_equal(config_set_arg(&c, "board.size=9x6", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "camera.source=replay", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "camera.intrinsics=/k.yaml", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'camera.replay_dir'"));
	assert_int_equal(config_set_arg(&c, "camera.source=v4l2", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "camera.device=", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'camera.device'"));
	assert_int_equal(config_set_arg(&c, "camera.device=/dev/video2", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "serial.port=", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'serial.port'"));
	assert_int_equal(config_check(NULL, &err), EC_EARG);
}

/* the synthetic camera's faults (D@T) and the live check's keys */
static void test_check_and_fault_keys(void **state)
{
	(void)state;
	config_defaults(&c);
	assert_double_equal(c.check_max_overlay_mm, 2.0, 0);
	assert_double_equal(c.check_window_s, 1.0, 0);
	assert_double_equal(c.synth_head_turn[0], 0, 0);
	assert_int_equal(load("camera.synthetic_head_turn_deg = 5@20\ncamera.synthetic_grid_move_mm = -20.5@7.25\n"
			      "check.max_overlay_mm = 1.5\n"),
			 EC_OK);
	assert_double_equal(c.synth_head_turn[0], 5, 0);
	assert_double_equal(c.synth_head_turn[1], 20, 0);
	assert_double_equal(c.synth_grid_move[0], -20.5, 0);
	assert_double_equal(c.synth_grid_move[1], 7.25, 0);
	assert_double_equal(c.check_max_overlay_mm, 1.5, 0);
	static char text[65536];
	assert_true(config_format(&c, text, sizeof text) > 0);
	assert_non_null(strstr(text, "camera.synthetic_head_turn_deg = 5@20\n"));
	assert_non_null(strstr(text, "camera.synthetic_grid_move_mm = -20.5@7.25\n"));
	assert_int_equal(load("camera.synthetic_head_turn_deg = off\n"), EC_OK);
	assert_double_equal(c.synth_head_turn[0], 0, 0);
	config_defaults(&c);
	assert_true(config_format(&c, text, sizeof text) > 0);
	assert_non_null(strstr(text, "camera.synthetic_grid_move_mm = off\n"));
	/* errors name file, line, key */
	expect_error("camera.id = x\ncamera.synthetic_head_turn_deg = 5\n", EC_EPARSE, "t.conf:2",
		     "'camera.synthetic_head_turn_deg'");
	expect_error("camera.synthetic_head_turn_deg = 5@\n", EC_EPARSE, "t.conf:1", "D@T");
	expect_error("camera.synthetic_head_turn_deg = @20\n", EC_EPARSE, "t.conf:1", "D@T");
	expect_error("camera.synthetic_head_turn_deg = 5@-1\n", EC_EPARSE, "t.conf:1", "D@T");
	expect_error("camera.synthetic_head_turn_deg = 500@1\n", EC_EPARSE, "'camera.synthetic_head_turn_deg'",
		     "amount '500'");
	expect_error("camera.synthetic_grid_move_mm = five@1\n", EC_EPARSE, "'camera.synthetic_grid_move_mm'", NULL);
	expect_error("check.window_s = 0\n", EC_EPARSE, "'check.window_s'", NULL);
	/* cross checks: a fault needs the synthetic camera; recheck_max_s >= recheck_s */
	config_defaults(&c);
	assert_int_equal(load("tool = /a.rom\ncamera.intrinsics = /k.yaml\ncamera.synthetic_grid_move_mm = 20@20\n"),
			 EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'camera.synthetic_grid_move_mm'"));
	assert_int_equal(config_set_arg(&c, "camera.source=synthetic", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_OK);
	/* a recorded eye stream is the synthetic camera's too */
	assert_int_equal(config_set_arg(&c, "camera.synthetic_eye_stream=/e.csv", &err), EC_OK);
	assert_string_equal(c.synth_eye_stream, "/e.csv");
	assert_int_equal(config_check(&c, &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "camera.source=v4l2", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "camera.device=/dev/video0", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'camera.synthetic_eye_stream'"));
	assert_int_equal(config_set_arg(&c, "camera.source=synthetic", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "camera.synthetic_eye_stream=", &err), EC_OK);
	assert_int_equal(config_set_arg(&c, "check.recheck_max_s=0.5", &err), EC_OK);
	assert_int_equal(config_check(&c, &err), EC_EPARSE);
	assert_non_null(strstr(err.msg, "'check.recheck_max_s'"));
}

static void test_restart_key(void **state)
{
	(void)state;
	static struct config a, b;
	config_defaults(&a);
	b = a;
	assert_null(config_restart_key(&a, &b));
	assert_int_equal(config_set_arg(&b, "sync.latency_ms=5", &err), EC_OK);
	assert_int_equal(config_set_arg(&b, "calib.n_motions=64", &err), EC_OK);
	assert_null(config_restart_key(&a, &b));   /* live keys only */
	assert_int_equal(config_set_arg(&b, "board.size=7x4", &err), EC_OK);
	assert_string_equal(config_restart_key(&a, &b), "board.size");
	b = a;
	assert_int_equal(config_set_arg(&b, "tool=/x.rom", &err), EC_OK);
	assert_string_equal(config_restart_key(&a, &b), "tool");
	b = a;
	assert_int_equal(config_set_arg(&b, "collect.max_pairs=1000", &err), EC_OK);
	assert_string_equal(config_restart_key(&a, &b), "collect.max_pairs");
	b = a;
	assert_int_equal(config_set_arg(&b, "lcm.url=memq://", &err), EC_OK);
	assert_string_equal(config_restart_key(&a, &b), "lcm.url");
	int n = config_key_count(), live = 0;
	assert_true(n > 20);
	for (int i = 0; i < n; i++) {
		const char *name, *help;
		int l;
		assert_int_equal(config_key_info(i, &name, &help, &l), EC_OK);
		assert_true(strlen(help) > 5);
		live += l;
	}
	assert_true(live > 0 && live < n);
	assert_int_equal(config_key_info(n, NULL, NULL, NULL), EC_EARG);
	assert_string_equal(config_camera_source_name(CONFIG_CAMERA_SYNTHETIC), "synthetic");
	assert_string_equal(config_camera_source_name(9), "?");
}

static void test_files(void **state)
{
	(void)state;
	config_defaults(&c);
	assert_int_equal(config_load_file(&c, "/nonexistent/endocald.conf", &err), EC_ENOTFOUND);
	assert_non_null(strstr(err.msg, "/nonexistent/endocald.conf"));
	assert_int_equal(config_load_file(&c, "/", &err), EC_ESYS);   /* a directory */
	/* the shipped example: every key documented there parses, and it restates the defaults */
	const char *top = getenv("ENDOCAL_TOP");
	char path[512];
	snprintf(path, sizeof path, "%s/systemd/endocald.conf", top ? top : ".");
	if (access(path, R_OK) != 0)
		fail_msg("%s missing (run from the top directory or set ENDOCAL_TOP)", path);
	static struct config d;
	config_defaults(&d);
	c = d;
	int rc = config_load_file(&c, path, &err);
	if (rc != EC_OK)
		fail_msg("%s", err.msg);
	/* the example adds the tool ROM and intrinsics a cart needs; otherwise the defaults */
	assert_int_equal(c.n_tools, 1);
	c.n_tools = 0;
	memset(c.tool_rom, 0, sizeof c.tool_rom);
	memset(c.intrinsics, 0, sizeof c.intrinsics);
	assert_memory_equal(&c, &d, sizeof c);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_values_and_syntax),
		cmocka_unit_test(test_errors_name_file_line_key),
		cmocka_unit_test(test_overrides),
		cmocka_unit_test(test_cross_checks),
		cmocka_unit_test(test_check_and_fault_keys),
		cmocka_unit_test(test_restart_key),
		cmocka_unit_test(test_files),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
