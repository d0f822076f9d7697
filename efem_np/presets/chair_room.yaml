# Chairs in scanned rooms: the chair preset as it was before its component seeds and mask completion,
# with the initial proposals anchored off the dominant planes (the two were not measured together).
# Walls and floor are most of a room scan; drawn uniformly, nearly all of the 100 anchors start on them.
# Chosen on make-scenes --setup room (README, 'Chairs in a room').
# Lengths marked (m) are metres; sdf thresholds are canonical units (fractions of the object size).
description: "chairs in scanned rooms: the chair preset, proposals anchored off floor and walls"
phase1_steps: 15
phase2_steps: 5
episodes: 1
init_count: [100]
init_radius: 0.35            # (m)
init_crop: sphere
anchor_planes: 6             # floor and walls (and large table tops): no anchors on them
anchor_plane_distance: 0.02  # (m)
anchor_plane_fraction: 0.05
error_radius: 0.65           # (m) E-step neighbourhood radius around the proposal centre
background_omega: 1.0e-4
joint_omega: 1.0e-4
schedule_end_step: 10
sdf_k: [5.0, 20.0]
sdf_th: [0.2, 0.15]
normal_k: [0.002, 0.003]     # per degree
normal_th: [120.0, 70.0]     # degrees
min_proposal_size: 300
min_size_density: 2500.0     # points/m² at which the 300 holds; a sparser scan lowers it in proportion (not the authors')
dedup_iou: 0.8
dedup_sdf_th: 0.04
joint_dedup_iou: 0.7
joint_dedup_sdf_th: 0.04
inclusion_th: 0.8
surface_overlap_th: 0.5      # after the last rejection: drop an instance whose surface lies this much on a
surface_overlap_tol: 0.1     # more confident one's, within this (canonical); not the authors' (1 = off)
surface_overlap_points: 0.3  # ... and this share of its points are that one's too
output_sdf_th: 0.05
output_normal_th: 180.0
stationary_sdf_th: 0.04
stationary_angle_th: 45.0
coverage_sdf_th: 0.04
coverage_angle_th: 45.0
retrieval_inlier_th: 0.05
retrieval_k: [23, 1, 1]      # candidates from z_inv, PCA projection, both
n_store: 30000
icp_iterations: 3
scale_radial: [0.125, 0.6]   # (m) radius about the up axis
scale_height: [0.0, 0.9]     # (m) half height along the up axis
orientation_range: [0.0, 180.0]
confidence_coverage_th: 0.4
mesh_resolution: 128
mesh_coarse: 32
gradient_band: true           # speed, same result: SDF gradients only where |sdf| is near enough for an angle to count
