# The reconstructor (ct_reconstruct reconstruct_node): scan bag + CAD mesh -> vertex-coloured mesh,
# annotated keyframe, report image (action /reconstructor/reconstruct). Read by
# launch/reconstruct.launch.py. Every value here is the core's default (ct_reconstruct.pipeline
# ReconstructOptions and its sections); change what your rig needs. Dotted parameter names are the
# nested keys below (e.g. segment.near). Units: metres, m^2, rad/s; `ros2 param describe` explains each.

reconstructor:
  ros__parameters:
    output_dir: ""                # goal's output_dir empty: here; both empty: beside the scan bag
    view_count: 12                # goal's view_count 0: this many views (0 here: every usable view)
    rig_file: ""                  # rig yaml as registration prior (e.g. config/rig_sim.yaml); "": none
    write_report: true            # also draw the report PNG
    max_velocity: 0.02            # rad/s: frames taken while the turntable turned faster are skipped
    min_sharpness_ratio: 0.5      # frames/views blurrier than this x the sharpest/median are skipped
    extra_views: 4                # at most this many views added where colouring is poor
    min_colored_fraction: 0.75    # below this, extra views are tried
    max_failed_views: 0           # views whose ICP fails may be dropped up to this count
    segment:
      near: 0.12                  # depth culling, m from the camera
      far: 0.9
      plane_distance: 0.004       # table plane RANSAC inlier distance
      max_disk_height: 0.05       # turntable disk searched up to this above the table (no rig file)
      height_margin: 0.003        # object points start this far above the table/disk
      max_height: 0.4             # the box grown from the table ends here
      hull_margin: 0.03           # table hull shrunk by this for the box's footprint
      cluster_distance: 0.006     # separate object clusters farther apart than this
      voxel_size: 0.002           # object cloud downsampling for ICP
      min_object_points: 300      # fewer: the object is not in view
    register:
      min_fitness: 0.5            # ICP below this fitness: not converged
      max_rmse: 0.004             # ICP above this inlier RMSE (m): not converged
      iterations: 30              # per coarse-to-fine stage
    color:
      method: projection          # projection | rigid | non_rigid (Open3D Color Map Optimization)
      iterations: 30              # optimizer iterations (rigid / non_rigid)
      depth_tolerance: 0.006      # vertex visible if its depth agrees this closely, m
      min_facing_cos: 0.25        # more oblique vertices take no colour
    patches:
      min_patch_area: 2.0e-05     # m^2: smaller activated islands are noise
      max_hole_area: 6.0e-05      # m^2: smaller holes inside a patch are filled
      max_label_distance: 0.02    # m: a labels-file point farther from every patch is an error
      split_touching: true        # split patches joined by a narrow neck
