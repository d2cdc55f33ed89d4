"""Why weights do not fit a network, in one line (torch's ``load_state_dict`` error is a multi-line list)."""
from __future__ import annotations

import re

_SIZE_MISMATCH = re.compile(r"size mismatch for (?P<name>[\w.]+): copying a param with shape "
                            r"torch\.Size\(\[(?P<file>[^\]]*)\]\) from checkpoint, the shape in current model is "
                            r"torch\.Size\(\[(?P<here>[^\]]*)\]\)")
_KEYS = re.compile(r"(?P<kind>Missing|Unexpected) key\(s\) in state_dict: (?P<keys>.*)")


def state_dict_mismatch(error: BaseException) -> str:
    """One line for a ``load_state_dict`` failure: how many tensors do not fit, the first with both shapes
    (``head.0.weight is [256, 3233] in the file, [256, 4001] for this map``), and missing or unexpected keys."""
    text = str(error)
    mismatches = list(_SIZE_MISMATCH.finditer(text))
    parts = []
    if mismatches:
        first = mismatches[0]
        more = f" (and {len(mismatches) - 1} more)" if len(mismatches) > 1 else ""
        parts.append(f"{len(mismatches)} tensor(s) of another shape: {first['name']} is [{first['file']}] in the "
                     f"file, [{first['here']}] for this map's network{more}")
    for match in _KEYS.finditer(text):
        keys = re.findall(r'"([^"]+)"', match["keys"])
        parts.append(f"{match['kind'].lower()} tensors {', '.join(keys[:3])}{' ...' if len(keys) > 3 else ''}")
    if not parts:
        return " ".join(text.split())
    return "; ".join(parts)
