# Figures that tell how well a scan was reconstructed.

uint32[] view_indices            # the scan views used
float64[] icp_fitness            # per used view: fraction of segmented points with a mesh match
float64[] icp_rmse               # per used view: RMS point-to-plane distance of the matches, metres
float64 colored_vertex_fraction  # fraction of mesh vertices that received colour from some view
float64 activated_fraction       # fraction of vertices classified as activated (touched, pink)
uint32 patch_count               # contact patches found
string[] patch_names             # the patches' labels, in label order (patch_count of them)
