/* lcm_client.c — an endocald client in C: prints the tracked tools' poses, then asks
 * for a calibration and prints X. Build: cc lcm_client.c $(pkg-config --cflags --libs endocal-lcm)
 * Run:   ./a.out [LCM_URL] [FRAMES]      (exit 0 when the daemon answered with X) */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <lcm/lcm.h>
#include <endocal/endocal_command.h>
#include <endocal/endocal_result.h>
#include <endocal/endocal_tracker_frame.h>

static int frames, done, status = 1;
static int64_t my_id;

static void on_frame(const lcm_recv_buf_t *rb, const char *ch, const endocal_tracker_frame *f, void *u)
{
	for (int i = 0; i < f->n_tools; i++) {
		const endocal_tool_pose *t = &f->tools[i];
		if (t->state == ENDOCAL_TOOL_POSE_VALID)   /* otherwise there is no pose */
			printf("pose %s frame %d: q %.4f %.4f %.4f %.4f  t %.2f %.2f %.2f mm\n", t->tool_id,
			       t->frame_number, t->T_tracker_from_tool.q[0], t->T_tracker_from_tool.q[1],
			       t->T_tracker_from_tool.q[2], t->T_tracker_from_tool.q[3], t->T_tracker_from_tool.t_mm[0],
			       t->T_tracker_from_tool.t_mm[1], t->T_tracker_from_tool.t_mm[2]);
	}
	frames++;
	(void)rb, (void)ch, (void)u;
}

static void on_result(const lcm_recv_buf_t *rb, const char *ch, const endocal_result *r, void *u)
{
	if (r->request_id != my_id)   /* someone else's answer, or an announcement */
		return;
	printf("answer %s: %s\n", r->status_name, r->message);
	if (r->status == 0 && r->has_x)
		printf("X q %.6f %.6f %.6f %.6f  t %.3f %.3f %.3f mm (%s, %d motions)\n", r->X.q[0], r->X.q[1],
		       r->X.q[2], r->X.q[3], r->X.t_mm[0], r->X.t_mm[1], r->X.t_mm[2], r->method, r->motions_used);
	status = r->status == 0 && r->has_x ? 0 : 1;
	done = 1;
	(void)rb, (void)ch, (void)u;
}

int main(int argc, char **argv)
{
	lcm_t *lcm = lcm_create(argc > 1 ? argv[1] : "udpm://239.255.76.67:7667?ttl=0");
	int want = argc > 2 ? atoi(argv[2]) : 10;
	if (!lcm)
		return fprintf(stderr, "lcm_create failed (no multicast route?)\n"), 1;
	endocal_tracker_frame_subscription_t *s = endocal_tracker_frame_subscribe(lcm, "ENDOCAL_TRACKER", on_frame, 0);
	endocal_result_subscribe(lcm, "ENDOCAL_RESULT", on_result, 0);
	while (frames < want)
		if (lcm_handle_timeout(lcm, 5000) <= 0)
			return fprintf(stderr, "no tracker frame for 5 s\n"), 1;
	endocal_tracker_frame_unsubscribe(lcm, s);
	my_id = (int64_t)time(NULL) << 20 | (rand() & 0xfffff);   /* any id the sender can recognise */
	endocal_command cmd = {.utime = (int64_t)time(NULL) * 1000000, .request_id = my_id,
			       .verb = ENDOCAL_COMMAND_CALIBRATE, .selection = ""};   /* "": daemon's defaults */
	endocal_command_publish(lcm, "ENDOCAL_COMMAND", &cmd);
	for (time_t t0 = time(NULL); !done && time(NULL) - t0 < 120;)
		lcm_handle_timeout(lcm, 1000);
	if (!done)
		fprintf(stderr, "no answer to request %lld in 120 s\n", (long long)my_id);
	lcm_destroy(lcm);
	return status;
}
