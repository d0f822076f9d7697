"""Solver hyper-parameters (`SolverConfig`) and the per-category YAML presets.

Presets live in ``efem_np/presets/<name>.yaml``. Each starts from the authors' inference config
for its scenes (named below), and the file itself says where it departs from it and why
(docs/method.md §3.13):

=================  ============================================================
``mug``            real mug scenes (``real_mugs_*``, the demo)
``mug_synthetic``  synthetic mug scenes (``sapien_mugs_*``)
``kitchen``        mug, bowl, bottle, can (``sapien_kit4cates_*``)
``chair``          real chair scenes (``real_chairs_*``)
``chair_synthetic`` synthetic chairs (``sapien_chairs_*``)
``chair_scannet``  ScanNet chairs (cylinder crops, 3 episodes, upright only)
``chair_room``     chairs in scanned rooms: ``chair`` with ``anchor_planes``
=================  ============================================================

    >>> cfg = load_preset("mug")                                   # a shipped preset
    >>> cfg = load_preset("mug", {"init_count": [200]})             # with overrides
    >>> cfg = load_preset("my_preset.yaml")                         # any YAML file
    >>> cfg.replace(phase2_steps=0)

Lengths named in metres (radii, scale-check ranges) are scene units; every SDF threshold is in the
prior's canonical units (a fraction of the object's size), as in the authors' code.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..families import DEFAULT_FAMILY

__all__ = ["SolverConfig", "load_preset", "preset_names", "parse_override"]

PRESET_DIR = Path(__file__).resolve().parent.parent / "presets"

_PAIRS = ("sdf_k", "sdf_th", "normal_k", "normal_th", "scale_radial", "scale_height", "orientation_range")


@dataclass(frozen=True)
class SolverConfig:
    """Every number of one prior's EM solve (docs/method.md §3 and §3.13).

    Parameters
    ----------
    phase1_steps, phase2_steps : int
        EM steps of the independent phase and of the joint phase (15 and 5).
    episodes : int
        Rounds of initialise → solve → accept; later rounds start only on unassigned points.
    init_count : tuple of int
        Initial proposals per episode (the last value repeats for further episodes).
    init_radius : float
        Radius of the initial crops (m).
    init_crop : {'sphere', 'cylinder'}
        Ball crops, or vertical cylinders (distance measured perpendicular to the up axis).
    anchor_planes : int
        Draw the initial proposals' centres only from points off the scene's up to this many
        dominant planes (`efem_np.geometry.find_planes`: floor, table, walls, each holding at
        least `anchor_plane_fraction` of the points, a point within `anchor_plane_distance` (m)
        of one being on it). The planes' points stay in the scene for everything else. 0 (the
        authors' method): centres drawn from all points, so in a room, where walls and floor are
        most of the scan, most proposals start on them and few on the objects.
    anchor_plane_distance, anchor_plane_fraction : float
    error_radius : float
        Radius of each proposal's E-step neighbourhood around its centre (m).
    background_omega, joint_omega : float
        Ω of the phase-1 Bernoulli and of the phase-2 categorical (background weight).
    schedule_end_step : int
        Global step at which the truncated-linear schedules reach their end values.
    sdf_k, sdf_th, normal_k, normal_th : (start, end)
        E-step weight W = exp(−(k_sdf·|sdf| [|sdf| ≤ th_sdf, else 100] + k_nrm·deg [deg ≤ th_nrm,
        else 100])); sdf in canonical units, deg in degrees.
    min_proposal_size : int
        A proposal with fewer inlier points is removed.
    min_size_density : float
        The surface density (points per m², `efem_np.geometry.surface_density`) at which
        ``min_proposal_size`` holds. `efem_np.segment` lowers the minimum in proportion on a
        sparser scene, so that it stands for the same surface area; never raises it. 0 (the
        authors'): a fixed count, so a sparse scan's objects can fall below it whole.
    dedup_iou, dedup_sdf_th : float
        Phase-1 duplicate removal: masks |sdf| < dedup_sdf_th, duplicates at IoU ≥ dedup_iou.
    joint_dedup_iou, joint_dedup_sdf_th, inclusion_th : float
        The same across all priors in phase 2, plus inclusion removal (contained share > inclusion_th).
    surface_overlap_th, surface_overlap_tol, surface_overlap_points : float
        After the last rejection, an instance is removed (its mask joining the other's) when more
        than ``surface_overlap_th`` of its reconstructed surface lies within
        ``surface_overlap_tol`` (canonical units) of a more confident instance's surface and more
        than ``surface_overlap_points`` of its points are that instance's too (not in the
        authors' code; ``surface_overlap_th`` 1 turns it off). Like the joint thresholds, taken
        from the first prior's config.
    output_sdf_th, output_normal_th : float
        Output mask: |sdf| < output_sdf_th and normal angle < output_normal_th.
    stationary_sdf_th, stationary_angle_th : float
        S1: share of the M-step samples within these sdf (canonical) and angle (deg) thresholds.
    coverage_sdf_th, coverage_angle_th : float
        S2: share of mesh samples with a scene point within this distance (canonical) and angle.
    retrieval_inlier_th : float
        Distance (canonical) under which a point counts as matched when choosing the best codebook
        candidate.
    retrieval_k : (k_inv, k_so3, k_joint)
        Codebook candidates taken by each of the three descriptors.
    n_store : int
        Points sampled on each reconstructed mesh for pose and coverage.
    icp_iterations : int
        Rotation-only ICP refinements of each candidate.
    scale_radial, scale_height : (low, high)
        Accepted radius about the up axis and half height along it of the posed mesh samples (m).
    orientation_range : (low, high)
        Accepted angle (deg) between the prior's up axis, posed, and the scene's up.
    confidence_coverage_th : float
        δ_C of the confidence C = S1 · min(S2, δ_C) / δ_C.
    mesh_resolution, mesh_coarse : int
        Final and first grid of the coarse-to-fine marching cubes (the authors: 128 from 32).
    reject_mesh_resolution : int
        Speed, not in the authors' method: the grid of the meshes that the rejection stage poses
        and scores (0, the default: `mesh_resolution`). The output meshes are still extracted at
        `mesh_resolution`, when they are first asked for.
    coarse_steps, coarse_fraction : int, float
        Speed, not in the authors' method: the E-steps of global steps 0 … coarse_steps − 1 see
        only a fixed random share `coarse_fraction` of the scene points (inlier counts are scaled
        back up by 1 / coarse_fraction for the size rule). Early proposals are many and blurry, and
        their neighbourhoods large, so this is where the decoder spends most of its time; W, the
        dedup masks and S1 are all estimated on the same subset, so they stay comparable across
        proposals. 0 (the default) is the faithful method. The "fast" variant of the README sets
        it; what it saves and what it costs in AP are measured there ("Segmentation speed"), and
        the presets leave it off because it costs AP.
    support_planes, support_plane_distance, support_plane_fraction : int, float (m), float
        The scene's support planes that component seeds and mask completion set aside: the
        largest plane always (the table or floor), each further one (box walls, shelf boards) only
        if it holds `support_plane_fraction` of the scene; a point within
        `support_plane_distance` of one lies on it.
    support_normal_angle : float
        Degrees (90, the default: off): a point near a support plane lies on it only if its normal
        is also within this angle of the plane's. The base of a mug or a chair's feet lie within
        `support_plane_distance` of the table or floor, but their normals are not the plane's, so
        they stay with the object for its component and its completed mask.
    support_plane_pieces : bool
        Not in the authors' method (False: off): a support plane after the first keeps only its
        connected pieces (`component_link`) that hold `support_plane_fraction` of the scene each
        (`efem_np.geometry.find_planes`, ``piece_link``). Without it, the flat tops of two large
        objects of one height can make a "plane" of 5 % of the scene, and a third of each
        object's points are then support, out of its component and its completed mask.
    mask_support_pieces : bool
        Not in the authors' method (False: off): the fits see the support planes as before, but
        mask completion may grow over the pieces of the planes after the first that hold under
        `support_plane_fraction` of the scene each (the flat tops of objects of one height), and
        every final mask then sheds the points of the other support pieces (the ring of table the
        |sdf| band takes in about an object's base). `efem_np.solver.support.shed_support`. On
        in the mug, kitchen and chair presets.
    support_share_th : float
        Not in the authors' method (1, the default: off): the last rejection stage of an episode
        rejects a proposal when more than this share of its output mask (|sdf| < `output_sdf_th`
        on its neighbourhood) lies on the support planes. An object's mask is the object, while a fit
        to a shelf board or a box wall is mostly the board's points, and such fits can score as
        high as a mug seen from one side. With `support_normal_angle` an object's own base is
        not on a plane, so its mask holds few plane points.
    planar_share_th : float
        Not in the authors' method (1, the default: off): the last rejection stage rejects a
        proposal when more than this share of its output mask lies on one plane, within
        `support_plane_distance` of it and with normals within 30° of its normal
        (`efem_np.solver.reject.planar_share`). It catches the fits to flat furniture that
        `support_share_th` cannot: a shelf's side panel, too small to be one of the support
        planes. A mug seen from one side has about a third of its mask on its largest such plane.
        The final masks, after ``mask_completion``, ``adopt_component_share`` and
        ``mask_support_pieces`` have changed them, are checked once more: shedding a board's top
        can leave a fit to the board with its underside or a strip of panel alone.
    component_link : float
        Two points off the support planes are connected when they are closer than this many median
        point spacings of the scene (the connected components of component seeds and mask completion).
    component_seeds : bool
        Not in the authors' method: besides the random crops, one initial proposal per connected
        component off the support planes, its crop the whole component, for every component of at
        least `min_proposal_size` points that fits in the E-step neighbourhood (radius about its
        centroid under `error_radius`). An object standing apart is then one component, and one
        proposal starts with all of it in view. It draws no random number, so the random crops
        are the same with and without it.
    seed_reach : float
        Not in the authors' method (0: off; else at least `error_radius`), m: with
        `component_seeds`, a component that reaches farther than `error_radius` from its centroid
        but not farther than this also gets a seed, and that proposal's E-step neighbourhood has
        this radius for as long as it lives, though beyond `error_radius` it holds only the points
        of that component; every other proposal keeps `error_radius`. The size
        test of `adopt_component_share` allows the same reach. A large object standing apart (an
        armchair) is otherwise cut off by the neighbourhood and gets no seed, while a radius this
        large for every proposal lets fits in piles take in their neighbours.
    mask_completion : float
        Not in the authors' method (0: off): every output mask grows over the points connected to
        it (`component_link`) that lie within this distance (canonical units) of its instance's
        reconstructed surface, off the support planes and outside every other instance's mask.
        The prior's reconstruction misses thin parts (a handle), whose points then fall outside
        the |sdf| band of the output mask, yet they hang on to the object's points.
    adopt_component_share : float
        Not in the authors' method (1, the default: off): after mask completion, an output mask
        that holds more than this share of a connected component off the support planes takes the
        whole component, when no other instance's mask holds any of it and the component fits in
        the E-step neighbourhood of its centroid (the size test of `component_seeds`). A fit that
        found most of an object standing apart but reconstructs it too small or tilted leaves the
        rest of the object beyond `mask_completion`'s band.
    mstep_guard : float
        Not in the authors' method (0, the default: off): a guard on the encoder, which stands in
        for the M-step, in phase 2. A proposal whose new latent explains less than this share of
        the scene points its previous latent did (its inliers against the previous step's) is
        evaluated again with the previous latent, and keeps whichever of the two has more
        inliers, as a generalised EM step keeps only an update that does not lose. A proposal is
        held so at most one step in a row: one whose latent the encoder cannot reproduce step
        after step is no fit; and never at the last step, whose E-step makes the output masks
        and which no later step can correct. The encoder sometimes gives one draw of an
        object's points half its scale, and the proposal then loses the object in one step and
        dies. On in the ``mug`` preset (0.5).
    latent_memory : float
        Not in the authors' method (0, the default: off): a memory of each proposal's best
        latent. From ``schedule_end_step`` on (where every step uses the same inlier thresholds;
        never during ``coarse_steps``, whose E-steps see a share of the points),
        each proposal remembers, within a phase, the latent of its step with the most inliers;
        when its inliers fall under this share of that count, the remembered latent is evaluated
        again at the current step and kept where it explains more of the scene, as a
        generalised EM step keeps only an update that does not lose. On a prior that
        reconstructs a partial view a little too small, EM shrinks a proposal step by step (each
        M-step draws only from what the last shape explains) until the scale check or the size
        limit removes it, or its mask covers a third of its object. A memory from the first
        step went back to early, too large latents, which the looser early thresholds favour.
        On in the ``chair`` and ``chair_scannet`` presets (0.8), where the chair prior shrinks
        proposals onto parts of chairs. Off in the mug and kitchen presets: it finds a tilted mug
        of a real pile whole, and on shelves it also keeps alive the fits to boards that EM
        would shrink away (README, "The shrinking proposal").
    latent_memory_start : int
        The first step whose inliers the memory counts (-1, the default: ``schedule_end_step``).
        Never earlier than ``coarse_steps``. Set to ``phase1_steps``, the memory works in phase 2
        only: phase 1 lets the hundreds of fits to nothing shrink away as before, and only the
        candidates that passed the first rejection stage are held.
    latent_memory_last : bool
        Whether the memory may hold a proposal at the last step (True, the default). That step's
        E-step makes the output masks and its scores. A latent held there was never re-encoded
        from its own samples, and on shelves the held mugs scored under false fits (README).
    plane_weight : bool
        Not in the authors' method (True: theirs): whether points on the support planes take E-step
        weight. With False they take none: no M-step draws them, so the encoder only ever sees
        points off the planes, and they count as no proposal's inliers. They can still fall in an
        output mask's |sdf| band. Meant for scenes where a prior would explain part of a box wall
        or shelf board beside an object and feed it back to the encoder.
    neighbourhood_scale : float
        Speed, not in the authors' method (0: off): the E-step neighbourhood of a proposal of scale
        s is cut to the ball (or cylinder) of radius ``min(error_radius, neighbourhood_scale · s)``,
        i.e. to canonical distance `neighbourhood_scale` from its centre. A shape fits in the unit
        cube of the canonical frame (|q| ≤ 0.87), and beyond about 1.2 a trained prior's SDF is
        almost never within a threshold, so these points carry almost no weight. Almost: the
        few that do change a solve's random course, so results differ from the full
        neighbourhood's.
    gradient_band : bool
        Speed (False: the authors' computation): evaluate the SDF gradient, whose reverse pass is
        most of the decoder's work, only at neighbourhood points with |sdf| no larger than
        the largest SDF threshold this step pairs with a normal angle (the weight's ``sdf_th``,
        ``stationary_sdf_th``, and ``output_sdf_th`` in the last step). Elsewhere the weight is at
        most e^-100 when computed, and is set to 0; no angle is read there.
    screen_cell : float
        Speed, not in the authors' method (0: off; needs `gradient_band`): the decoder first runs
        on one point per cube of this side (canonical units, in each proposal's frame) of every
        neighbourhood, and computes a point's own SDF only where that representative's |sdf|, less
        `screen_lipschitz` times their distance, is not beyond every threshold the step reads (the
        `gradient_band` and the dedup thresholds). Elsewhere that difference is kept as the SDF's
        magnitude, a lower bound of it. Where the bound holds this is exact: every weight, inlier,
        score and mask is what the full evaluation gives, up to float32 rounding (a matrix
        product's rounding depends on the rows it is computed with).
    screen_lipschitz : float
        How fast the prior's SDF may change per canonical unit for `screen_cell` (an exact
        distance field changes by at most 1). No bound holds for a trained network by
        construction, so the E-step checks it: each step reports the largest change per unit it
        saw between a representative and a point evaluated exactly (``lipschitz_seen`` in the
        step profile), and the solve warns when that exceeds this value.
    description : str
    """

    phase1_steps: int = 15
    phase2_steps: int = 5
    episodes: int = 1
    init_count: tuple = (400,)
    init_radius: float = 0.07
    init_crop: str = "sphere"
    anchor_planes: int = 0
    anchor_plane_distance: float = 0.02
    anchor_plane_fraction: float = 0.05
    error_radius: float = 0.11
    background_omega: float = 1e-4
    joint_omega: float = 1e-4
    schedule_end_step: int = 10
    sdf_k: tuple = (3.0, 30.0)
    sdf_th: tuple = (0.1, 0.07)
    normal_k: tuple = (0.003, 0.006)
    normal_th: tuple = (90.0, 60.0)
    min_proposal_size: int = 300
    min_size_density: float = 0.0
    dedup_iou: float = 0.7
    dedup_sdf_th: float = 0.04
    joint_dedup_iou: float = 0.7
    joint_dedup_sdf_th: float = 0.04
    inclusion_th: float = 0.8
    surface_overlap_th: float = 0.5
    surface_overlap_tol: float = 0.1
    surface_overlap_points: float = 0.3
    output_sdf_th: float = 0.04
    output_normal_th: float = 180.0
    stationary_sdf_th: float = 0.03
    stationary_angle_th: float = 30.0
    coverage_sdf_th: float = 0.03
    coverage_angle_th: float = 30.0
    retrieval_inlier_th: float = 0.04
    retrieval_k: tuple = (10, 3, 3)
    n_store: int = 5000
    icp_iterations: int = 3
    scale_radial: tuple = (0.03, 0.08)
    scale_height: tuple = (0.015, 0.1)
    orientation_range: tuple = (0.0, 180.0)
    confidence_coverage_th: float = 0.4
    mesh_resolution: int = 128
    mesh_coarse: int = 32
    reject_mesh_resolution: int = 0
    coarse_steps: int = 0
    coarse_fraction: float = 1.0
    support_planes: int = 6
    support_plane_distance: float = 0.006
    support_plane_fraction: float = 0.05
    support_normal_angle: float = 90.0
    support_share_th: float = 1.0
    planar_share_th: float = 1.0
    component_link: float = 2.5
    component_seeds: bool = False
    seed_reach: float = 0.0
    support_plane_pieces: bool = False
    mask_support_pieces: bool = False
    mask_completion: float = 0.0
    adopt_component_share: float = 1.0
    mstep_guard: float = 0.0
    latent_memory: float = 0.0
    latent_memory_start: int = -1
    latent_memory_last: bool = True
    plane_weight: bool = True
    neighbourhood_scale: float = 0.0
    gradient_band: bool = False
    screen_cell: float = 0.0
    screen_lipschitz: float = 4.0
    description: str = field(default="", compare=False)

    def __post_init__(self):
        fix = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        for name in _PAIRS + ("init_count", "retrieval_k"):
            value = getattr(self, name)
            if isinstance(value, (int, float)) and name == "init_count":
                value = (value,)
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"invalid solver setting `{name}`: expected a list, got {value!r}")
            fix(name, tuple(value))
        self.validate()

    def validate(self) -> None:
        def bad(key, msg):
            raise ValueError(f"invalid solver setting `{key}`: {msg}")

        for key in ("phase1_steps", "phase2_steps", "schedule_end_step", "icp_iterations", "coarse_steps",
                    "anchor_planes", "support_planes"):
            if not isinstance(getattr(self, key), int) or getattr(self, key) < 0:
                bad(key, f"expected an int >= 0, got {getattr(self, key)!r}")
        for key in ("episodes", "min_proposal_size", "n_store", "mesh_resolution", "mesh_coarse"):
            if not isinstance(getattr(self, key), int) or getattr(self, key) < 1:
                bad(key, f"expected an int >= 1, got {getattr(self, key)!r}")
        if not self.init_count or any(not isinstance(c, int) or c < 0 for c in self.init_count):
            bad("init_count", f"expected a list of ints >= 0, got {list(self.init_count)}")
        if len(self.retrieval_k) != 3 or any(not isinstance(c, int) or c < 0 for c in self.retrieval_k) \
                or sum(self.retrieval_k) < 1:
            bad("retrieval_k", f"expected three ints >= 0, not all 0, got {list(self.retrieval_k)}")
        if self.init_crop not in ("sphere", "cylinder"):
            bad("init_crop", f"expected 'sphere' or 'cylinder', got {self.init_crop!r}")
        for key in _PAIRS:
            pair = getattr(self, key)
            if len(pair) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in pair):
                bad(key, f"expected two numbers, got {list(pair)}")
        for key in ("scale_radial", "scale_height", "orientation_range"):
            if getattr(self, key)[0] > getattr(self, key)[1]:
                bad(key, f"expected low <= high, got {list(getattr(self, key))}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type == "float" and (isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0):
                bad(f.name, f"expected a number >= 0, got {v!r}")
        for key in ("component_seeds", "support_plane_pieces", "mask_support_pieces", "plane_weight", "gradient_band",
                    "latent_memory_last"):
            if not isinstance(getattr(self, key), bool):
                bad(key, f"expected true or false, got {getattr(self, key)!r}")
        for key in ("init_radius", "error_radius", "anchor_plane_distance", "support_plane_distance"):
            if not getattr(self, key) > 0:
                bad(key, f"expected a length > 0 (m), got {getattr(self, key)!r}")
        if self.seed_reach and not self.seed_reach >= self.error_radius:
            bad("seed_reach", f"expected 0 (off) or a length >= error_radius ({self.error_radius!r} m), got "
                              f"{self.seed_reach!r}")
        if not 0 < self.support_normal_angle <= 90:
            bad("support_normal_angle", f"expected degrees in (0, 90], got {self.support_normal_angle!r}")
        for key in ("support_share_th", "planar_share_th", "adopt_component_share"):
            if not getattr(self, key) <= 1:
                bad(key, f"expected a share in [0, 1] (1: off), got {getattr(self, key)!r}")
        if not self.mstep_guard <= 1:
            bad("mstep_guard", f"expected a share in [0, 1] (0: off), got {self.mstep_guard!r}")
        if not self.latent_memory <= 1:
            bad("latent_memory", f"expected a share in [0, 1] (0: off), got {self.latent_memory!r}")
        if isinstance(self.latent_memory_start, bool) or not isinstance(self.latent_memory_start, int) \
                or self.latent_memory_start < -1:
            bad("latent_memory_start", f"expected a step >= 0, or -1 for schedule_end_step, got "
                                       f"{self.latent_memory_start!r}")
        if not self.component_link > 0:
            bad("component_link", f"expected a number of point spacings > 0, got {self.component_link!r}")
        if isinstance(self.coarse_fraction, bool) or not isinstance(self.coarse_fraction, (int, float)) \
                or not 0 < self.coarse_fraction <= 1:
            bad("coarse_fraction", f"expected a share in (0, 1], got {self.coarse_fraction!r}")
        if self.screen_cell > 0 and not self.gradient_band:
            bad("screen_cell", f"{self.screen_cell!r} needs gradient_band: true (a screened point's weight is 0, "
                               f"as outside the band); set screen_cell to 0 for every gradient")
        if not self.screen_lipschitz > 0:
            bad("screen_lipschitz", f"expected a number > 0, got {self.screen_lipschitz!r}")
        if not self.confidence_coverage_th > 0:
            bad("confidence_coverage_th", f"expected > 0, got {self.confidence_coverage_th!r}")
        for key in ("mesh_resolution", "reject_mesh_resolution"):
            res = getattr(self, key)
            if key == "reject_mesh_resolution" and res == 0:
                continue
            if not isinstance(res, int) or res < 1:
                bad(key, f"expected an int >= 1, got {res!r}")
            levels = res // self.mesh_coarse
            if res % self.mesh_coarse or levels & (levels - 1) or self.mesh_coarse < 2:
                bad(key, f"must be mesh_coarse ({self.mesh_coarse}) times a power of two, got {res}")

    @property
    def reject_resolution(self) -> int:
        """The grid of the rejection stage's meshes."""
        return self.reject_mesh_resolution or self.mesh_resolution

    # -- helpers ------------------------------------------------------------------------------------
    def replace(self, **changes) -> "SolverConfig":
        return dataclasses.replace(self, **_checked_overrides(changes))

    def init_count_for(self, episode: int) -> int:
        return self.init_count[min(episode, len(self.init_count) - 1)]

    def scaled(self, factor: float) -> "SolverConfig":
        """The same config for a scene scaled by `factor` (every metric length times it).

        Canonical-unit thresholds and angles are scale-free and stay as they are.
        """
        f = float(factor)
        if not f > 0:
            raise ValueError(f"The parameter `factor` must be > 0; got {factor!r}")
        return dataclasses.replace(self, init_radius=self.init_radius * f, error_radius=self.error_radius * f,
                                   seed_reach=self.seed_reach * f,
                                   anchor_plane_distance=self.anchor_plane_distance * f,
                                   support_plane_distance=self.support_plane_distance * f,
                                   scale_radial=tuple(v * f for v in self.scale_radial),
                                   scale_height=tuple(v * f for v in self.scale_height))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


_FIELDS = {f.name for f in dataclasses.fields(SolverConfig)}


def _checked_overrides(values: Mapping[str, Any]) -> dict:
    unknown = sorted(set(values) - _FIELDS)
    if unknown:
        raise ValueError(f"unknown solver setting `{unknown[0]}`" + (f" (and {unknown[1:]})" if len(unknown) > 1 else "")
                         + f"; valid settings are {', '.join(sorted(_FIELDS))}")
    out = {}
    for k, v in values.items():
        # YAML and the CLI give 1e-4 as a float but 5 as an int: fields typed float accept either.
        if isinstance(v, list):
            v = tuple(v)
        out[k] = v
    return out


def preset_names() -> list[str]:
    """Names of the presets shipped with the package."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def _read_yaml(path: Path) -> dict:
    import yaml

    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ValueError(f"preset file {path} must hold a mapping of settings; got {type(data).__name__}")
    return data


def load_preset(preset=None, overrides: Mapping[str, Any] | None = None, *, default: str = DEFAULT_FAMILY) -> SolverConfig:
    """A `SolverConfig` from a preset name, a YAML path, a mapping, or an existing config.

    Parameters
    ----------
    preset : str, path, mapping, SolverConfig or None
        A shipped preset name (see `preset_names`), a path to a YAML file of settings, a mapping
        of settings applied on top of the `default` preset, or a config (returned as is). None
        gives the `default` preset.
    overrides : mapping, optional
        Settings applied last.
    default : str
        The preset that mappings and None start from.

    Raises
    ------
    ValueError
        For an unknown preset name or an unknown setting (the message names it).
    """
    if isinstance(preset, SolverConfig):
        cfg = preset
    elif isinstance(preset, Mapping):
        cfg = load_preset(default).replace(**dict(preset))
    elif preset is None or isinstance(preset, (str, os.PathLike)):
        name = default if preset is None else os.fspath(preset)
        path = Path(name)
        if path.suffix.lower() not in (".yaml", ".yml"):
            path = PRESET_DIR / f"{name}.yaml"
            if not path.is_file():
                raise ValueError(f"The parameter `preset` must be one of {', '.join(preset_names())}, a .yaml "
                                 f"file or a mapping of settings; got {name!r}")
        elif not path.is_file():
            raise FileNotFoundError(f"preset file {path} does not exist")
        cfg = SolverConfig(**_checked_overrides(_read_yaml(path)))
    else:
        raise TypeError(f"The parameter `preset` must be a preset name, a path, a mapping or a SolverConfig; "
                        f"got {type(preset).__name__}")
    return cfg.replace(**dict(overrides)) if overrides else cfg


def parse_override(text: str) -> tuple[str, Any]:
    """``"key=value"`` (value in YAML syntax: ``init_count=[200]``, ``init_crop=cylinder``) → (key, value)."""
    import yaml

    key, sep, value = str(text).partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"a setting must read KEY=VALUE (e.g. init_count=[200]); got {text!r}")
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError as e:
        raise ValueError(f"the value of setting `{key}` is not valid YAML: {value!r} ({e})") from None
    _checked_overrides({key: parsed})
    return key, parsed
