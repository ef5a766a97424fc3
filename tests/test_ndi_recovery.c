/* test_ndi_recovery.c — the driver's recovery on a virtual clock (tests/ndi_mock.h):
 * timeouts, retries and the reconnect, a vanished port and the back-off, a rejected
 * reply and the wait for a quiet line, late replies and request/reply pairing, bad
 * replies while draining. Exact counts, fast. */
#include "ec_test.h"

#include "ndi_mock.h"

static void test_timeout_retry_then_reconnect(void **state)
{
	(void)state;
	tracking_world(1, 1500);
	/* 150 ms of silence: one or two timeouts, retries, no reconnect */
	M.mute = 1;
	run_until(M.now + 150 * MS_);
	M.mute = 0;
	run_until(M.now + 500 * MS_);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_true(k->timeouts >= 1 && k->timeouts <= 2);
	assert_int_equal(k->reconnects, 0);
	assert_true(k->frames_lost >= 8);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	/* silent for good: retries (3) exhausted -> RECONNECT; the device hangs until a break */
	M.mute = 1;
	dev.tracking = 1;
	run_until(M.now + 450 * MS_);
	assert_int_equal(k->reconnects, 1);
	assert_int_equal(ndi_driver_last_status(&drv), EC_ETIMEOUT);
	assert_true(strstr(ndi_driver_last_error(&drv), "reconnecting") != NULL);
	/* reopen, INIT at 9600 unanswered (device at 115200) -> break -> RESET -> set-up */
	run_until(M.now + 3000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(k->breaks, 1);
	assert_int_equal(M.breaks, 1);
	assert_int_equal(k->resets, 1);
	assert_int_equal(k->setups, 2);
	assert_int_equal(frames[n_frames - 1].session, 2);
	assert_int_equal(frames[n_frames - 1].frame_index + 1 <= 60 * 3, 1);
}

static void test_port_vanishes_backoff(void **state)
{
	(void)state;
	tracking_world(1, 1500);
	M.vanish = 1;
	M.present = 0;
	int64_t t_lost = M.now;
	run_until(M.now + 1 * MS_); /* the next process call reads the error */
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_RECONNECT);
	assert_int_equal(k->port_lost, 1);
	assert_int_equal(ndi_driver_fd(&drv), -1);
	assert_int_equal(ndi_driver_events(&drv), 0);
	/* back-off: 250, 500, 1000, 1000 ms between open attempts */
	int64_t dl = ndi_driver_deadline_ns(&drv);
	assert_true(dl - t_lost >= 249 * MS_ && dl - t_lost <= 252 * MS_);
	run_until(dl);
	assert_int_equal(k->open_failures, 1);
	assert_int_equal(ndi_driver_deadline_ns(&drv) - M.now, 500 * MS_);
	run_until(ndi_driver_deadline_ns(&drv));
	assert_int_equal(ndi_driver_deadline_ns(&drv) - M.now, 1000 * MS_);
	run_until(ndi_driver_deadline_ns(&drv));
	assert_int_equal(ndi_driver_deadline_ns(&drv) - M.now, 1000 * MS_);
	assert_int_equal(k->open_failures, 3);
	/* plugged in again; the device kept its 115200 and its tracking */
	M.present = 1;
	run_until(M.now + 4000 * MS_);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_int_equal(k->setups, 2);
	assert_int_equal(k->reconnects, 1);
	assert_true(k->breaks >= 1);
}

static void test_rest_of_broken_reply_skipped(void **state)
{
	(void)state;
	/* a BX header rejected, then the rest of that reply: bytes that happen to read as an
	 * ASCII line with a hex CRC ('ABCD1234' CR; float data can) are skipped with the rest,
	 * not counted as a second CRC error: one damaged reply, one error, one retry */
	tracking_world(1, 1500);
	M.mute = 1;
	run_until(M.now + 5 * MS_);
	assert_true(drv.waiting);
	static const uint8_t broken[] = {0xC4, 0xA5, 0x10, 0x00, 0x00, 0x00, 'A', 'B', 'C', 'D', '1', '2', '3', '4', '\r'};
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	const uint64_t garbage0 = k->garbage_bytes;
	assert_int_equal(ndi_driver_feed(&drv, broken, 6, M.now), 0);
	assert_true(drv.quiet_wait);
	assert_int_equal(ndi_driver_feed(&drv, broken + 6, sizeof broken - 6, M.now + MS_), 0);
	M.mute = 0;
	run_until(M.now + 1000 * MS_);
	print_message("broken header and its rest: %llu CRC errors, %llu format errors, %llu retries, %llu garbage bytes\n",
		      (unsigned long long)k->crc_errors, (unsigned long long)k->format_errors,
		      (unsigned long long)k->retries, (unsigned long long)(k->garbage_bytes - garbage0));
	assert_int_equal(k->crc_errors, 1);
	assert_int_equal(k->format_errors, 0);
	assert_int_equal(k->retries, 1);
	assert_int_equal(k->timeouts, 0);
	assert_int_equal(k->garbage_bytes - garbage0, sizeof broken - 6);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_true(k->frames > 60);
}

static void test_noise_ends_quiet_wait(void **state)
{
	(void)state;
	/* a rejected BX header makes the driver wait for a quiet line before it asks again;
	 * a line that never goes quiet (noise every 10 ms, device silent) must not hold it
	 * there: the wait ends after the reply timeout, the request fails, and after the
	 * retries the driver reconnects */
	tracking_world(1, 1500);
	M.mute = 1;
	run_until(M.now + 5 * MS_);
	assert_true(drv.waiting);
	static const uint8_t bad_header[6] = {0xC4, 0xA5, 0x10, 0x00, 0x00, 0x00};
	assert_int_equal(ndi_driver_feed(&drv, bad_header, sizeof bad_header, M.now), 0);
	assert_true(drv.quiet_wait);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_int_equal(k->crc_errors, 1);
	uint64_t retries0 = k->retries;
	static const uint8_t noise[1] = {'x'};
	for (int i = 0; i < 300; i++) { /* 3 s */
		run_until(M.now + 10 * MS_);
		ndi_driver_feed(&drv, noise, sizeof noise, M.now);
	}
	assert_true(k->retries > retries0);
	assert_true(k->reconnects >= 1);
}

/* Largest |t_frame - the instant the frame became current| over frames[from..to). */
static double max_map_error_ns(size_t from, size_t to)
{
	double worst = 0;
	for (size_t i = from; i < to; i++) {
		uint32_t tick = frames[i].frame - dev.frame_start;
		double t_cur = (double)dev.t_boot_ns + (double)tick * 1e9 / 60.0;
		double e = fabs((double)frames[i].t_frame_ns - t_cur);
		if (e > worst)
			worst = e;
		assert_true(frames[i].t_frame_ns <= frames[i].t_arrival_ns);
	}
	return worst;
}

static void test_late_reply_keeps_pairing(void **state)
{
	(void)state;
	/* the device answers one BX request 150 ms late, beyond the 100 ms reply timeout,
	 * and answers the retry (sent meanwhile) right after it. The late reply carries the
	 * frame of the first request: timed from the retry's send time it would move the
	 * frame-number map ~80 ms later for good, and a new request sent on it would find
	 * the retry's reply still due (one reply behind from then on) */
	tracking_world(1, 3000);
	const size_t before = n_frames;
	assert_true(before > 150);
	const double err_before = max_map_error_ns(120, before);
	assert_int_equal(M.overlaps, 0);
	M.late_next = 1;
	M.late_ns = 150 * MS_;
	run_until(M.now + 3000 * MS_);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	assert_int_equal(M.late_sent, 1);
	assert_int_equal(k->timeouts, 1);
	assert_int_equal(k->reconnects, 0);
	assert_int_equal(ndi_driver_state(&drv), NDI_STATE_TRACKING);
	assert_true(n_frames > before + 150);
	const double err_after = max_map_error_ns(before, n_frames);
	print_message("late reply: pose time vs truth max %.0f us before, %.0f us after; overlapping requests %ld\n",
		      err_before / 1e3, err_after / 1e3, M.overlaps);
	assert_true(err_before < MAP_ABS_TOL_NS);
	assert_true(err_after < MAP_ABS_TOL_NS);
	/* only the retry went out while a reply was due; every later request waited for it */
	assert_int_equal(M.overlaps, 1);
	assert_int_equal(k->late_replies, 1);
	assert_int_equal(k->requests_written_off, 0);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);

	/* the other case a reply after a timeout can be: the device dropped the requests
	 * (150 ms deaf) and answers only the retry. Taken as the answer to the oldest
	 * request, the bound is looser but true; the requests left are written off after a
	 * reply timeout of silence, and request and reply are paired again */
	const size_t mid = n_frames;
	const uint64_t timeouts0 = k->timeouts;
	M.mute = 1;
	run_until(M.now + 150 * MS_);
	M.mute = 0;
	run_until(M.now + 3000 * MS_);
	const uint64_t dropped = k->timeouts - timeouts0;
	assert_true(dropped >= 1 && dropped <= 2);
	assert_int_equal(k->requests_written_off, dropped);
	assert_int_equal(k->late_replies, 2);
	assert_int_equal(k->reconnects, 0);
	assert_int_equal(M.overlaps, 1);
	assert_true(n_frames > mid + 150);
	const double err_drop = max_map_error_ns(mid, n_frames);
	print_message("dropped requests: %llu written off, pose time vs truth max %.0f us\n",
		      (unsigned long long)k->requests_written_off, err_drop / 1e3);
	assert_true(err_drop < MAP_ABS_TOL_NS);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);
}

static void test_bad_reply_while_draining(void **state)
{
	(void)state;
	/* a late reply, and the reply to the retry (sent at the timeout) damaged: that reply
	 * answered the retry, so the driver asks again at once; it must not wait a reply
	 * timeout of silence for an answer that has come, nor leave the damage unretried */
	tracking_world(1, 3000);
	const struct ndi_driver_counters *k = ndi_driver_counters(&drv);
	const uint64_t lost0 = k->frames_lost;
	M.late_next = 1;
	M.late_ns = 150 * MS_;
	M.corrupt_after_late = 1;
	run_until(M.now + 2000 * MS_);
	print_message("late reply, then a bad one: %llu timeouts, %llu CRC errors, %llu retries, %llu written off, "
		      "%llu frames lost\n",
		      (unsigned long long)k->timeouts, (unsigned long long)k->crc_errors, (unsigned long long)k->retries,
		      (unsigned long long)k->requests_written_off, (unsigned long long)(k->frames_lost - lost0));
	assert_int_equal(M.late_sent, 1);
	assert_int_equal(M.corrupted, 1);
	assert_int_equal(k->timeouts, 1);
	assert_int_equal(k->crc_errors, 1);
	assert_int_equal(k->retries, k->timeouts + k->crc_errors);
	assert_int_equal(k->requests_written_off, 0);
	assert_int_equal(k->reconnects, 0);
	assert_int_equal(M.overlaps, 1);
	/* the late reply's 150 ms (9 frames) and the damaged one's frame, no drain wait on top */
	assert_true(k->frames_lost - lost0 <= 11);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);

	/* the same with a byte of that reply lost: truncated after quiet_ms, retried */
	const uint64_t lost1 = k->frames_lost, retries1 = k->retries;
	M.late_next = 1;
	M.corrupt_after_late = 2;
	run_until(M.now + 2000 * MS_);
	print_message("late reply, then a truncated one: %llu truncated, %llu retries, %llu written off, %llu frames "
		      "lost\n",
		      (unsigned long long)k->truncated, (unsigned long long)(k->retries - retries1),
		      (unsigned long long)k->requests_written_off, (unsigned long long)(k->frames_lost - lost1));
	assert_int_equal(M.late_sent, 2);
	assert_int_equal(M.corrupted, 2);
	assert_int_equal(k->timeouts, 2);
	assert_int_equal(k->truncated, 1);
	assert_int_equal(k->retries, k->timeouts + k->crc_errors + k->truncated);
	assert_int_equal(k->requests_written_off, 0);
	assert_true(k->frames_lost - lost1 <= 11);
	assert_int_equal(k->frames_lost, k->frames_lost_stalled);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_timeout_retry_then_reconnect), cmocka_unit_test(test_port_vanishes_backoff),
		cmocka_unit_test(test_rest_of_broken_reply_skipped), cmocka_unit_test(test_noise_ends_quiet_wait),
		cmocka_unit_test(test_late_reply_keeps_pairing),     cmocka_unit_test(test_bad_reply_while_draining),
	};
	return cmocka_run_group_tests(tests, group_setup, group_teardown);
}
