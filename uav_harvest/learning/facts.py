"""Facts about a map's Q-network: trainable parameters and the inference FLOPs of the paper's Table 2
variants (``uav-harvest model info`` and the evaluation report)."""
from __future__ import annotations

from typing import cast

from uav_harvest.sim.maps import load_map

VARIANT_LABELS = {
    "none": "no map processing (M x M map)",
    "centered": "centering only ((2M-1) x (2M-1) map)",
    "global_local": "centering + global-local maps (ours)",
}
FLOP_NOTE = (
    "FLOPs counted by torch.utils.flop_counter.FlopCounterMode: 2 per multiply-add of convolutions and "
    "matrix products, nothing for bias, ReLU or pooling. The paper's Table 2 (TensorFlow graph profiler) "
    "evidently counts the same way: the centering variants agree to 1 % (80.5 vs 80, 217.4 vs 217); what its "
    "profiler added or left out elsewhere is not known, so expect differences of a few percent."
)


def model_info(map_name_or_path: str) -> dict:
    """Parameters and MFLOPs of the Table 2 variants for a map (see :data:`FLOP_NOTE`)."""
    import torch  # deferred: torch

    from uav_harvest.learning.model import (  # deferred: torch
        PAPER_MFLOPS,
        QNetwork,
        count_parameters,
        inference_flops,
        table2_variants,
    )

    grid_map = load_map(map_name_or_path)
    torch.set_num_threads(1)
    variants = table2_variants((grid_map.width, grid_map.height), grid_map.global_pool, grid_map.local_size)
    return {
        "map": grid_map.name,
        "global_pool": grid_map.global_pool,
        "local_size": grid_map.local_size,
        "global_shape": list(cast(QNetwork, variants["global_local"]).global_shape),
        "parameters": count_parameters(variants["global_local"]),
        "parameters_by_variant": {name: count_parameters(module) for name, module in variants.items()},
        "mflops": {name: inference_flops(module, module.example_inputs()) / 1e6 for name, module in variants.items()},
        "paper_mflops": PAPER_MFLOPS.get(grid_map.name),
        "flop_convention": FLOP_NOTE,
    }
