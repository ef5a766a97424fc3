"""Prints the tracked tools' poses, asks endocald for a calibration, prints X (exit 0 if given).
Run: python3 lcm_client.py [LCM_URL] [FRAMES]   (needs endocal_lcm and an lcm binding)"""
import os, sys, time
import lcm
from endocal_lcm import DEFAULT_URL, command, result, tool_pose, tracker_frame

lc, frames, answer = lcm.LCM(sys.argv[1] if len(sys.argv) > 1 else DEFAULT_URL), [], []
want, my_id = int(sys.argv[2]) if len(sys.argv) > 2 else 10, os.getpid() << 32 | int(time.time())
def on_frame(channel, data):
    frames.append(tracker_frame.decode(data))
    for t in (t for t in frames[-1].tools if t.state == tool_pose.VALID):  # else: no pose
        print("pose", t.tool_id, t.frame_number, "q", t.T_tracker_from_tool.q, "t_mm", t.T_tracker_from_tool.t_mm)
def on_result(channel, data):
    r = result.decode(data)
    answer.extend([r] if r.request_id == my_id else [])  # not another's answer or an announcement
sub, _ = lc.subscribe("ENDOCAL_TRACKER", on_frame), lc.subscribe("ENDOCAL_RESULT", on_result)
while len(frames) < want and lc.handle_timeout(5000) > 0: pass
lc.unsubscribe(sub) if len(frames) >= want else sys.exit("no tracker frame for 5 s")
cmd = command()
cmd.utime, cmd.request_id, cmd.verb = int(time.time() * 1e6), my_id, command.CALIBRATE  # "" and 0: defaults
lc.publish("ENDOCAL_COMMAND", cmd.encode())
for _ in range(120):
    if answer or lc.handle_timeout(1000) < 0: break
r = answer[0] if answer else sys.exit("no answer in 120 s")
print("answer", r.status_name, r.message, "\nX q", r.X.q, "t_mm", r.X.t_mm, r.method, r.motions_used)
sys.exit(0 if r.status == 0 and r.has_x else 1)
