"""Where a Stable-Baselines3 model and its VecNormalize statistics lie, as SB3 and rl-zoo3 save them.

A policy trained under VecNormalize and flown without its statistics sees observations on another
scale and flies as another policy (a −190 PPO prints −1399), silently. So the statistics are looked
for beside the model in the layouts that write them, and used, saying so:

- rl-zoo3's experiment folder: `<folder>/<ENV_ID>.zip` (or `best_model.zip`) with
  `<folder>/<ENV_ID>/vecnormalize.pkl` (its `stats_path`);
- a model downloaded from a hub with rl-zoo3: `<name>.zip` beside `vec_normalize.pkl`;
- SB3's own examples: `vec_normalize.pkl` or `vecnormalize.pkl` beside the zip.

A folder given as --policy is such an experiment folder: its model is `<ENV_ID>.zip`, else
`best_model.zip`, else its only zip. Nothing here reads a file's contents.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .zip_members import ForeignModelError

STATS_NAMES = ("vecnormalize.pkl", "vec_normalize.pkl")


@dataclass(frozen=True)
class Located:
    """The model zip, the VecNormalize file to use (None: none), and how it was chosen."""

    model: Path
    vecnormalize: Path | None
    how: str  # "given", "found beside the model", "refused by --no-vecnormalize", "none found"


def model_path(policy: str | Path, env: str) -> Path:
    """The zip a --policy names: the path itself, or the model of an experiment folder."""
    p = Path(policy)
    if not p.is_dir():
        return p
    env_id = env.partition(":")[2] if ":" in env and not env.partition(":")[2].isidentifier() else env
    for name in (f"{env_id}.zip", "best_model.zip"):
        if (p / name).is_file():
            return p / name
    zips = sorted(q.name for q in p.glob("*.zip") if q.is_file())
    if len(zips) == 1:
        return p / zips[0]
    if not zips:
        raise ForeignModelError(f"--policy {p} is a folder with no model zip in it (rl-zoo3 saves {env_id}.zip there)")
    raise ForeignModelError(f"--policy {p} is a folder with {len(zips)} model zips ({', '.join(zips[:4])}); name one")


def beside(model: Path, env: str) -> Path | None:
    """The VecNormalize file saved with `model`, in the layouts above; None where there is none."""
    env_id = env.partition(":")[2] if ":" in env and not env.partition(":")[2].isidentifier() else env
    folder = model.parent
    candidates = [folder / sub / name for sub in dict.fromkeys((model.stem, env_id)) for name in STATS_NAMES]
    candidates += [folder / name for name in STATS_NAMES]
    return next((c for c in candidates if c.is_file()), None)


def locate(policy: str | Path, env: str, vecnormalize: str | None, refuse_found: bool = False) -> Located:
    model = model_path(policy, env)
    if vecnormalize:
        return Located(model, Path(vecnormalize), "given")
    found = beside(model, env)
    if found is None:
        return Located(model, None, "none found")
    if refuse_found:
        return Located(model, None, f"{found} refused by --no-vecnormalize")
    return Located(model, found, "found beside the model")
