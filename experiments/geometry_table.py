"""Which geometry describes a set of grasp poses? Fit a manifold Gaussian to synthetic
end-effector poses in every 3D coordinate system and print the covariance log-determinants
(the selection criterion of the paper, eq. 6; smallest wins).

Three built-in data sets, poses in the object frame (z up), gripper approaching the object:

- ``ring``: from every direction around a vertical axis, level, pointing at the axis
  (a cylinder such as the chips can);
- ``face``: from one side, level, pointing along -x (one face of a box);
- ``cap``: from a cap of directions within 60 degrees of +z, pointing at the centre (a sphere).

    python -m experiments.geometry_table --samples 12 --seed 0 --out results/geometry_table
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from torchgeom import ManifoldGaussian, UnitQuaternion, systems_3d
from torchgeom.rotations import approach_frame, quaternion_to_matrix

F64 = torch.float64


def _jitter(rotation: torch.Tensor, scale: float, g: torch.Generator) -> torch.Tensor:
    """Rotations turned by small random rotations of about ``scale`` radians."""
    q = UnitQuaternion()
    noise = q.exp(0.5 * scale * torch.randn(*rotation.shape[:-2], 3, dtype=F64, generator=g), q.origin())
    return rotation @ quaternion_to_matrix(noise)


def synthetic_poses(kind: str, n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` grasp poses ``(position (n, 3), rotation (n, 3, 3))`` of data set ``kind``."""
    noise = lambda *shape: torch.randn(*shape, dtype=F64, generator=g)  # noqa: E731
    if kind == "ring":
        phi = 2 * math.pi * torch.rand(n, dtype=F64, generator=g)
        radial = torch.stack((torch.cos(phi), torch.sin(phi), torch.zeros_like(phi)), -1)
        position = (0.25 + 0.005 * noise(n, 1)) * radial + torch.stack(
            (torch.zeros(n, dtype=F64), torch.zeros(n, dtype=F64), 0.1 + 0.005 * noise(n)), -1
        )
        approach = -radial
    elif kind == "face":
        position = torch.tensor([0.25, 0.0, 0.1], dtype=F64) + torch.tensor([0.005, 0.03, 0.005], dtype=F64) * noise(
            n, 3
        )
        approach = torch.tensor([-1.0, 0.0, 0.0], dtype=F64).expand(n, 3)
    elif kind == "cap":
        polar = (math.pi / 3) * torch.rand(n, dtype=F64, generator=g).sqrt()
        azimuth = 2 * math.pi * torch.rand(n, dtype=F64, generator=g)
        direction = torch.stack(
            (torch.sin(polar) * torch.cos(azimuth), torch.sin(polar) * torch.sin(azimuth), torch.cos(polar)), -1
        )
        position = (0.2 + 0.005 * noise(n, 1)) * direction
        approach = -direction
    else:
        raise ValueError(f"kind must be one of 'ring', 'face', 'cap', got {kind!r}")
    return position, _jitter(approach_frame(approach), 0.05, g)


def logdet_table(n: int, seed: int) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """``{data set: {system name: score}}`` for the three data sets, under both criteria:
    ``log|Sigma|`` (the paper's) and ``log|Sigma| + 2 E[log|det J|]`` (``likelihood``, see
    :meth:`torchgeom.Skill.fit`)."""
    g = torch.Generator().manual_seed(seed)
    logdet, likelihood = {}, {}
    for kind in ("ring", "face", "cap"):
        position, rotation = synthetic_poses(kind, n, g)
        logdet[kind], likelihood[kind] = {}, {}
        for s in systems_3d():
            value = ManifoldGaussian.fit(s.manifold, s.encode(position, rotation)).logdet().item()
            logdet[kind][s.name] = value
            likelihood[kind][s.name] = value + 2 * s.log_volume(position).mean().item()
    return logdet, likelihood


def _print_table(title: str, table: dict[str, dict[str, float]]) -> None:
    names = [s.name for s in systems_3d()]
    print(title)
    print(f"{'data set':<10}" + "".join(f"{n:>14}" for n in names) + f"{'selected':>14}")
    for kind, row in table.items():
        print(f"{kind:<10}" + "".join(f"{row[n]:>14.2f}" for n in names) + f"{min(row, key=row.get):>14}")


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--samples", type=int, default=12, help="poses per data set (default 12)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("results/geometry_table"), help="output folder")
    args = parser.parse_args(argv)
    if args.samples < 2:
        parser.error(f"--samples must be >= 2 to estimate a covariance, got {args.samples}")
    table, likelihood = logdet_table(args.samples, args.seed)
    _print_table("log|Sigma| of the pose Gaussian (6-D tangent space; the paper's criterion, smallest wins)", table)
    _print_table(
        "log|Sigma| + 2 E[log|det J|] (the likelihood criterion: one scale for radians and metres)", likelihood
    )
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"samples": args.samples, "seed": args.seed, "logdet": table, "likelihood": likelihood}
    (args.out / "logdet.json").write_text(json.dumps(record, indent=2))
    print(f"wrote {args.out / 'logdet.json'}")
    return table


if __name__ == "__main__":
    main()
