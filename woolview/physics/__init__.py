"""The chapter-5 fracture simulator: AnisoMPM on Warp, for fleeces pulled apart.

A before photo becomes a :class:`Body` (SLIC fibre clusters, a fibre direction per
cluster, particles inside the fleece); a :class:`PullPath` says where grippers hold
it and how they move (from the user, or inferred from a registration); and
:func:`simulate` pulls it with MLS-MPM and anisotropic phase-field damage, giving
particle positions and damage at frames and the paths of tracked points.
:func:`run_simulation` does all of it from two photo files to an output folder.
:func:`fit_material` fits the material by CMA-ES so that simulated pulls look like
the real ones (5.3-5.6), and :func:`physics_correspondences` turns a simulated
pull into ``physics`` correspondences near the tear (fig. 5.1).

Names load on first use, so importing this package does not start Warp.
"""

from __future__ import annotations

from .._lazy import lazy_getattr

_LAZY = {
    "Body": ".body",
    "FibreField": ".body",
    "build_body": ".body",
    "fibre_clusters": ".body",
    "fibre_directions": ".body",
    "sample_in_mask": ".body",
    "to_grey": ".body",
    "MaterialParams": ".material",
    "SimulationParams": ".material",
    "SolverSettings": ".material",
    "load_params": ".material",
    "material_params": ".material",
    "parse_params": ".material",
    "align_mesh": ".mesh",
    "deform_mesh": ".mesh",
    "export_mesh": ".mesh",
    "load_mesh": ".mesh",
    "mesh_from_mask": ".mesh",
    "sample_in_mesh": ".mesh",
    "Ground": ".mpm",
    "Grippers": ".mpm",
    "MPMSolver": ".mpm",
    "SimulationError": ".mpm",
    "stable_dt": ".mpm",
    "Gripper": ".pull",
    "PullPath": ".pull",
    "RegistrationArrays": ".pull",
    "infer_pull": ".pull",
    "load_pull": ".pull",
    "load_registration": ".pull",
    "parse_pull": ".pull",
    "registration_from_maps": ".pull",
    "damage_image": ".render",
    "damage_rgb": ".render",
    "particle_mask": ".render",
    "render_particles": ".render",
    "FitCase": ".fit",
    "FitError": ".fit",
    "FitResult": ".fit",
    "FitSettings": ".fit",
    "ParamRange": ".fit",
    "evaluate_candidate": ".fit",
    "fit_material": ".fit",
    "load_case": ".fit",
    "plot_history": ".fit",
    "prepare_case": ".fit",
    "save_case": ".fit",
    "score_simulation": ".fit",
    "PhysicsCorrespondences": ".correspond",
    "load_material": ".correspond",
    "physics_correspondences": ".correspond",
    "region_pull": ".correspond",
    "shipped_material_path": ".correspond",
    "SimulationResult": ".driver",
    "run_simulation": ".driver",
    "write_simulation": ".driver",
    "simulate": ".driver",
    "simulation_errors": ".driver",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_getattr(__name__, _LAZY)
