# One view of a turntable scan, recorded in the scan bag once the view's frames are captured.

std_msgs/Header header      # stamp: when the view's first frame was captured
string trial_id
string keyframe_name        # which grasp this scan records, e.g. initial, final
uint32 view_index           # 0-based
uint32 view_count           # views planned for the scan
float64 target_angle        # turntable angle asked for, radians
float64 angle               # turntable angle measured at capture, radians
bool settled                # the turntable had stopped within tolerance before capture
uint32 frames_recorded      # colour+depth frame pairs written for this view
