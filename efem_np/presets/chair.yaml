# Real chairs: the authors' real_chairs_{z,so3,pile} configs (docs/method.md §3.13).
# Lengths marked (m) are metres; sdf thresholds are canonical units (fractions of the object size).
description: "real chair scenes (authors' real_chairs_* configs)"
phase1_steps: 15
phase2_steps: 5
episodes: 2                  # not the authors' (1): a second round of proposals on what the first left; a chair
init_count: [100, 100]       #   whose proposals all shrank away gets another start (their ScanNet config has 3)
init_radius: 0.35            # (m)
init_crop: sphere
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
component_seeds: true        # not the authors': one extra proposal per object standing apart (solver/support.py)
seed_reach: 0.85             # (m) not the authors': ... also one reaching past error_radius, with a neighbourhood this wide
                             #   (a real chair 1 m tall reaches 0.8 m from its centroid)
support_normal_angle: 60     # a support plane's points face along its normal: chair feet are not the floor
mask_completion: 0.3         # not the authors': masks grow over attached points this near the reconstruction
adopt_component_share: 0.5   # not the authors': a mask holding most of a component no other instance touches takes all of it
mask_support_pieces: true    # not the authors': masks take objects' flat tops (small pieces of a later support plane) and shed the floor ring
latent_memory: 0.8           # not the authors': from schedule_end_step on, a proposal whose inliers fall under 0.8 of
                             #   its best goes back to that latent where it explains more (the chair prior shrinks onto parts)
