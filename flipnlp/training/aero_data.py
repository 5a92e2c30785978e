"""Aerodynamic tables: the engineering-model stand-in for the paper's RANS data, and CSV I/O.

The paper's CFD data (Starship S31, forward flaps flat, aft flaps folded 80°)
is not public. :func:`engineering_coefficients` builds a documented stand-in
(``docs/aero.md``): Jorgensen's slender-body model (NASA TR R-474, 1977) for
the 9 m × 50 m body plus flat-plate normal forces for the flaps. It is an
engineering model, not CFD.

Conventions: α is the angle from the body axis (base → nose) to the velocity,
counter-clockwise [deg]; lift is along the velocity rotated +90°; CM is
positive counter-clockwise about the moment reference point. Coefficients use
``q S_ref`` and ``q S_ref L_ref``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flipnlp.errors import InputError

COLUMNS = ("alpha_deg", "CL", "CD", "CM")
METADATA_KEYS = ("reference_area_m2", "reference_length_m", "moment_ref_from_nose_m")


@dataclass(frozen=True)
class Geometry:
    """The stand-in vehicle: body, flaps and the model constants (SI, docs/aero.md)."""

    length_m: float = 50.0
    diameter_m: float = 9.0
    nose_length_m: float = 12.0
    crossflow_efficiency: float = 0.66  # Jorgensen's η for L/d = 5.6
    crossflow_cd: float = 0.5  # C_dc of a circular cylinder at supercritical Re (~6e7)
    axial_cd_nose_first: float = 0.2
    axial_cd_base_first: float = 0.9
    plate_cn: float = 1.17  # flat plate broadside
    forward_flap_area_m2: float = 60.0  # both flaps, deployed flat
    forward_flap_from_nose_m: float = 9.0
    aft_flap_area_m2: float = 80.0  # both flaps
    aft_flap_from_nose_m: float = 45.0
    aft_flap_fold_deg: float = 80.0  # folded towards the leeward (back) side
    aft_flap_cn_convex: float = 1.0  # flow onto the belly: folded flaps in the lee, convex
    aft_flap_cn_concave: float = 1.6  # flow onto the back: folded flaps form a cup
    moment_ref_from_nose_m: float = 30.0  # the centre of mass

    @property
    def base_area_m2(self) -> float:
        return np.pi * self.diameter_m**2 / 4.0

    @property
    def planform_area_m2(self) -> float:
        cylinder = self.diameter_m * (self.length_m - self.nose_length_m)
        return cylinder + 2.0 / 3.0 * self.diameter_m * self.nose_length_m  # parabolic nose

    @property
    def planform_centroid_from_nose_m(self) -> float:
        cyl_area = self.diameter_m * (self.length_m - self.nose_length_m)
        nose_area = self.planform_area_m2 - cyl_area
        cyl_x = 0.5 * (self.length_m + self.nose_length_m)
        nose_x = 0.6 * self.nose_length_m  # centroid of a parabolic planform from its tip
        return (cyl_area * cyl_x + nose_area * nose_x) / self.planform_area_m2


def engineering_coefficients(alpha_deg: np.ndarray, g: Geometry = Geometry()) -> np.ndarray:
    """(CL, CD, CM) of the stand-in model at ``alpha_deg``, referenced to the base area and length.

    Returns an array (3, N).
    """
    a = np.radians(np.asarray(alpha_deg, float))
    s, c = np.sin(a), np.cos(a)
    wrapped = np.arctan2(s, c)
    area = g.base_area_m2
    # normal force along +e_n (the body normal at +90°) and its position from the nose
    pieces = [
        # Jorgensen potential term, nose-first only (the blunt base carries no slender-body lift)
        (-np.where(c > 0, np.sin(2 * wrapped) * np.cos(wrapped / 2), 0.0), 2.0 / 3.0 * g.nose_length_m),
        # Jorgensen viscous crossflow
        (
            -g.crossflow_efficiency * g.crossflow_cd * g.planform_area_m2 / area * s * np.abs(s),
            g.planform_centroid_from_nose_m,
        ),
        (-g.plate_cn * g.forward_flap_area_m2 / area * s * np.abs(s), g.forward_flap_from_nose_m),
        (
            -np.where(s > 0, g.aft_flap_cn_convex, g.aft_flap_cn_concave)
            * g.aft_flap_area_m2
            * np.cos(np.radians(g.aft_flap_fold_deg))
            / area
            * s
            * np.abs(s),
            g.aft_flap_from_nose_m,
        ),
    ]
    normal = sum(f for f, _ in pieces)
    axial = -np.where(c > 0, g.axial_cd_nose_first, g.axial_cd_base_first) * c * np.abs(c)
    moment = sum((g.moment_ref_from_nose_m - x) * f for f, x in pieces) / g.length_m
    cd = -(axial * c + normal * s)
    cl = -axial * s + normal * c
    return np.stack([cl, cd, moment])


@dataclass(frozen=True)
class AeroTable:
    """Coefficient table with the reference values needed to use it."""

    alpha_deg: np.ndarray
    coefficients: np.ndarray  # (3, N): CL, CD, CM
    reference_area_m2: float
    reference_length_m: float
    moment_ref_from_nose_m: float

    def to_csv(self) -> str:
        lines = ["# flipnlp aerodynamic table: alpha from the body axis to the velocity, counter-clockwise"]
        lines += [f"# {key} = {getattr(self, key)!r}" for key in METADATA_KEYS]
        lines.append(",".join(COLUMNS))
        for i, alpha in enumerate(self.alpha_deg):
            lines.append(",".join([f"{alpha:.6g}"] + [f"{v:.12g}" for v in self.coefficients[:, i]]))
        return "\n".join(lines) + "\n"


def stand_in_table(alpha_deg: np.ndarray, g: Geometry = Geometry()) -> AeroTable:
    return AeroTable(
        np.asarray(alpha_deg, float),
        engineering_coefficients(alpha_deg, g),
        g.base_area_m2,
        g.length_m,
        g.moment_ref_from_nose_m,
    )


def write_table(path: Path, table: AeroTable) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(table.to_csv())
    return path


def read_table(path: Path) -> AeroTable:
    """Read and validate a CSV table (see :meth:`AeroTable.to_csv` for the format).

    Raises
    ------
    InputError
        Missing file, metadata or column, NaN/Inf values, or angles that are
        not strictly increasing within [0, 360).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"aero table {path}: {exc.strerror or exc}") from None
    meta, rows, header = {}, [], None
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        if line.startswith("#"):
            if "=" in line:
                key, value = (part.strip() for part in line[1:].split("=", 1))
                meta[key] = value
            continue
        cells = [cell.strip() for cell in line.split(",")]
        if header is None:
            header = cells
            if tuple(header) != COLUMNS:
                raise InputError(f"aero table {path}: header must be {','.join(COLUMNS)}, got {line!r}")
            continue
        try:
            values = [float(cell) for cell in cells]
        except ValueError:
            raise InputError(f"aero table {path}: line {number}: not a number in {line!r}") from None
        if len(values) != len(COLUMNS):
            raise InputError(f"aero table {path}: line {number}: expected {len(COLUMNS)} values")
        rows.append(values)
    for key in METADATA_KEYS:
        if key not in meta:
            raise InputError(f"aero table {path}: missing metadata line '# {key} = ...'")
    try:
        ref = {key: float(meta[key]) for key in METADATA_KEYS}
    except ValueError:
        raise InputError(f"aero table {path}: metadata values must be numbers") from None
    data = np.asarray(rows, float)
    if data.shape[0] < 4:
        raise InputError(f"aero table {path}: needs at least 4 rows, got {data.shape[0]}")
    if not np.all(np.isfinite(data)):
        raise InputError(f"aero table {path}: contains NaN or infinite values")
    alpha = data[:, 0]
    if np.any(np.diff(alpha) <= 0):
        raise InputError(f"aero table {path}: alpha_deg must increase strictly (no duplicates)")
    if alpha[0] < 0 or alpha[-1] >= 360:
        raise InputError(f"aero table {path}: alpha_deg must lie in [0, 360)")
    return AeroTable(alpha, data[:, 1:].T.copy(), **ref)
