"""Commands a policy is conditioned on, extracted from a robot motion (docs/commands.md).

- `contacts`: per-frame contact labels (robot bodies - object, feet - floor) and the
  full body + object state, by replaying the motion kinematically in MuJoCo.
- `velocity`: v_t, the root's velocity in the heading frame and its yaw rate, quantized.
- `phase`: c_t, the debounced hand-object contact phase.
- `stream`: `extract_commands` and the npz / MCAP / PNG writers.
- `summary`: the phases and velocity ranges of a clip, as a rich table.
"""

from commands.contacts import ContactLabels, label_contacts, load_contacts, save_contacts
from commands.phase import contact_phase, debounce, runs
from commands.stream import CommandStream, extract_commands, write_outputs
from commands.velocity import heading_velocity, quantize

__all__ = [
    "CommandStream",
    "ContactLabels",
    "contact_phase",
    "debounce",
    "extract_commands",
    "heading_velocity",
    "label_contacts",
    "load_contacts",
    "quantize",
    "runs",
    "save_contacts",
    "write_outputs",
]
