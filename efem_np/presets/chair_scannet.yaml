# ScanNet chairs: the authors' scannet_chairs_{val,test} configs (docs/method.md §3.13).
# Lengths marked (m) are metres; sdf thresholds are canonical units (fractions of the object size).
description: "ScanNet chairs (authors' scannet_chairs_* configs): cylinder crops, 3 episodes, upright only"
phase1_steps: 15
phase2_steps: 5
episodes: 3
init_count: [300, 200, 100]
init_radius: 0.35            # (m)
init_crop: cylinder
error_radius: 0.6            # (m) E-step neighbourhood radius around the proposal centre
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
orientation_range: [0.0, 35.0]
confidence_coverage_th: 0.4
mesh_resolution: 128
mesh_coarse: 32
gradient_band: true           # speed, same result: SDF gradients only where |sdf| is near enough for an angle to count
latent_memory: 0.8           # not the authors': from schedule_end_step on, a proposal whose inliers fall under 0.8 of
                             #   its best goes back to that latent where it explains more (the chair prior shrinks onto parts)
