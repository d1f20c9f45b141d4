"""What the app's words mean, for tooltips: presets, stage methods, settings,
layers and glyphs. One place, so that a new preset or method gets its help here."""

from __future__ import annotations

PRESET_HELP: dict[str, str] = {
    "rigid": "rigid: SIFT features, RANSAC outlier filter and one affine map for the whole "
             "fleece. The baseline: fast, but wool that stretched or tore is mapped wrongly.",
    "sparse": "sparse (thesis ch. 3): SIFT features, the ARAP rigidity filter and an "
              "as-rigid-as-possible mesh deformation. The default.",
    "flow": "flow: sparse, plus an optical flow between the before photo and the warped "
            "after photo on the kept wool, which adds correspondences for the last "
            "pixels; wool beside the tear that no correspondence holds stretches on. A "
            "little slower than sparse, closer on moved wool.",
    "dense": "dense (thesis ch. 4): sparse, plus more correspondences grown from the "
             "sparse ones near the skirting edge by a trained classifier, where the wool's "
             "look is distinctive; wool beside the tear that no correspondence holds "
             "stretches on. Slower, finer near the edge.",
    "physics": "physics (thesis ch. 5, experimental): dense, plus correspondences from a "
               "simulation of the wool being pulled (AnisoMPM); on the shared fleeces no "
               "more accurate than dense. Slowest.",
}
DETECTOR_HELP: dict[str, str] = {
    "sift": "SIFT: scale-invariant keypoints and descriptors (the default; best on wool)",
    "kaze": "KAZE: keypoints in a non-linear scale space (slower, sometimes more on "
            "smooth wool)",
    "akaze": "AKAZE: a faster KAZE with binary descriptors",
    "orb": "ORB: fast binary keypoints (fewer and less reliable on wool)",
    "brisk": "BRISK: fast binary keypoints",
}
FILTER_HELP: dict[str, str] = {
    "arap": "arap: the ARAP rigidity filter (thesis Alg. 1): keeps matches whose "
            "neighbours move with them nearly rigidly; copes with bending wool",
    "ransac": "ransac: keeps the matches one affine map explains (the rigid baseline)",
    "none": "none: keep every ratio-test match (outliers included)",
}
DEFORM_HELP: dict[str, str] = {
    "arap": "arap: a triangle mesh over the before fleece bent as rigidly as possible "
            "onto the matches (the default)",
    "ed": "ed: Embedded Deformation: a graph of nodes, each with its own affine map",
    "tps": "tps: a thin-plate spline through the matches (smooth, no mesh)",
    "affine": "affine: one affine map (shear and scale) for the whole fleece",
    "similarity": "similarity: one rotation, scale and shift",
    "rigid": "rigid: one rotation and shift",
}
SPACING_HELP = ("Mesh spacing: the distance between the vertices of the ARAP mesh, in "
                "before-photo pixels. Smaller follows finer bends and tears, but every "
                "solve (and each re-solve while you edit) takes longer.")
CLASSIFIER_HELP = ("Dense classifier: the trained model that accepts or rejects the dense "
                   "correspondences (the dense and physics presets). 'shipped' is the one "
                   "woolview comes with; 'Other file…' takes a .npz written by "
                   "woolview train-dense.")
CLASSIFIER_UNUSED_HELP = "Only the dense and physics presets use a dense classifier."
PRESET_BOX_HELP = ("Preset: a named set of stage settings (the thesis's variants, and flow). "
                   "Choosing one replaces the settings below; changing those afterwards keeps "
                   "the rest.")
LAYER_HELP: dict[str, str] = {
    "putative": "Putative: ratio-test matches the outlier filter rejected (hidden by default)",
    "kept": "Kept: sparse matches the filter kept; they pull the deformation (handles)",
    "dense": "Dense: correspondences the dense stage grew near the edge, and those the "
             "optical-flow refinement added on kept wool (the flow and dense presets)",
    "physics": "Physics: correspondences from the pull simulation",
    "manual": "Manual: correspondences you added (A)",
    "markers": "Markers: ○ a marker seen in both photos (paired before ↔ after), "
               "× a marker with no partner (a before marker on removed wool)",
    "line": "Skirting line: where kept and removed wool meet on the before photo",
    "removed": "Removed wool: before-photo wool that maps outside the after fleece",
    "confidence": "Confidence: how sure the registration is at each before pixel, red "
                  "(unsure) through yellow to green (sure); the skirting line is dashed "
                  "magenta where it is below 0.5 (check those stretches by eye). Below 0.5 "
                  "the map follows a spline through the nearby correspondences rather than "
                  "the mesh. Worked out in the background after each re-solve while this "
                  "layer is on",
}
GLYPH_LEGEND = (
    "<span style='color:#9aa0a8'>● active handle &nbsp;○ inactive (ignored) &nbsp;"
    "· layers of 400+ points<br>"
    "Markers: ◯ paired before ↔ after &nbsp;✕ no partner (removed wool)<br>"
    "Selected: white ring (marker: dashed square) &nbsp;Hover: dashed cyan ring</span>")
"""The legend under the layer toggles (rich text)."""
