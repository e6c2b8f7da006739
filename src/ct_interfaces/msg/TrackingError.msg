# How closely a simulated robot hand follows one frame of a contact series (ct_robot hand_controller_node).

std_msgs/Header header        # stamp: when measured; frame_id: the hand's world frame
string series_id              # the series the frame belongs to
uint32 frame_index            # the frame's index in that series
string hand                   # which hand (mapping file name), e.g. foam, shadow
string[] labels               # the labels the hand followed at this frame (those the frame has and the hand maps)
float64[] distance            # per label: fingertip to its target c_t,i, metres
float64[] contact_iou         # per label: achieved contact (MuJoCo contacts -> mesh vertices) vs served patch
float64 reward                # the paper's r_t = -sum_i distance_i^2, m^2
