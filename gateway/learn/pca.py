"""Table I: principal-component contribution rates of the candidate features (eq. 2).

The paper centres the data and takes eigenvalues of the covariance matrix (scikit-learn's PCA); its table reads as
unscaled (each eigenvalue carries the units of the feature that dominates it), so a feature's place
in it depends on its units as much as on its information. We therefore report both:

* unscaled — covariance of the SI-unit features (the paper's computation);
* standardised — covariance of z-scores (the correlation matrix), which is unit-free.

Each principal component is labelled with the feature that has the largest |loading| in its
eigenvector, which is how a per-feature table like Table I can be read.

Selection rule (stated, applied to either variant): walk the components in decreasing eigenvalue until
their cumulative contribution reaches `threshold` (default 0.99, which gives the paper's three
components on the paper's numbers: 47.80 + 47.39 + 4.75 = 99.94 %); select each component's
dominant feature, skipping a feature already selected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.decomposition import PCA

from ..errors import UserError

DEFAULT_THRESHOLD = 0.99

PAPER_TABLE_I = (
    ("Steering wheel angle", 117.383, 0.4780), ("Velocity (x axis)", 116.385, 0.4739),
    ("Steering wheel torque", 11.674, 0.0475), ("Turning radius", 0.033, 0.0001),
    ("Linear acceleration (x,y,z axis)", 0.032, 0.0001), ("Velocity (y,z axis)", 0.03, 0.0001),
    ("Angular velocity (x,y,z)", 0.027, 0.0001), ("Front right wheel speed", 0.021, 0.0001),
    ("Front left wheel speed", 0.004, 0.0), ("Rear right wheel speed", 0.004, 0.0),
    ("Rear left wheel speed", 0.001, 0.0),
)
PAPER_SELECTED = ("measured_angle", "torque", "speed")


@dataclass(frozen=True)
class PcaResult:
    features: tuple[str, ...]
    standardised: bool
    eigenvalues: np.ndarray      # descending
    contribution: np.ndarray     # Cr, eq. (2)
    dominant: tuple[str, ...]    # feature with the largest |loading| per component
    loadings: np.ndarray         # [component, feature]
    selected: tuple[str, ...]
    threshold: float
    n_samples: int

    def rows(self) -> list[dict]:
        cumulative = np.cumsum(self.contribution)
        return [{"component": i + 1, "dominant_feature": self.dominant[i], "eigenvalue": float(self.eigenvalues[i]),
                 "cr": float(self.contribution[i]), "cumulative": float(cumulative[i])}
                for i in range(len(self.features))]

    @classmethod
    def from_dict(cls, data: dict) -> PcaResult:
        """Back from `to_dict` (the JSON `analyze pca` writes), to redraw its table and figure."""
        rows = data["rows"]
        return cls(features=tuple(data["features"]), standardised=bool(data["standardised"]),
                   eigenvalues=np.array([r["eigenvalue"] for r in rows]),
                   contribution=np.array([r["cr"] for r in rows]),
                   dominant=tuple(r["dominant_feature"] for r in rows), loadings=np.array(data["loadings"]),
                   selected=tuple(data["selected"]), threshold=float(data["threshold"]),
                   n_samples=int(data["n_samples"]))

    def to_dict(self) -> dict:
        return {"standardised": self.standardised, "features": list(self.features), "rows": self.rows(),
                "selected": list(self.selected), "threshold": self.threshold, "n_samples": self.n_samples,
                "loadings": self.loadings.tolist()}


def contribution_rates(matrix: np.ndarray, features: list[str] | tuple[str, ...], standardised: bool,
                       threshold: float = DEFAULT_THRESHOLD) -> PcaResult:
    """PCA of `matrix` [samples, features] (rows with a non-finite value must be removed first)."""
    data = np.asarray(matrix, dtype=float)
    if data.ndim != 2 or data.shape[1] != len(features):
        raise UserError(f"PCA: matrix shape {data.shape} does not match {len(features)} features")
    if data.shape[0] < len(features) + 1:
        raise UserError(f"PCA: need more than {len(features)} samples, got {data.shape[0]}")
    if not np.all(np.isfinite(data)):
        raise UserError("PCA: the feature matrix holds non-finite values")
    if not 0 < threshold <= 1:
        raise UserError(f"PCA: threshold must be in (0, 1], got {threshold}")
    centred = data - data.mean(axis=0)
    if standardised:
        spread = centred.std(axis=0, ddof=1)
        constant = [f for f, s in zip(features, spread, strict=True) if s == 0]
        if constant:
            raise UserError(f"PCA: feature(s) {', '.join(constant)} are constant; standardising needs variance")
        centred = centred / spread
    # scikit-learn's PCA: eigenvalues of the covariance (n − 1) in decreasing order, via the SVD
    pca = PCA(svd_solver="full").fit(centred)
    eigenvalues = pca.explained_variance_
    loadings = pca.components_
    total = eigenvalues.sum()
    contribution = eigenvalues / total if total > 0 else np.zeros_like(eigenvalues)
    dominant = tuple(features[int(np.argmax(np.abs(row)))] for row in loadings)
    selected: list[str] = []
    cumulative = 0.0
    for i, rate in enumerate(contribution):
        if dominant[i] not in selected:
            selected.append(dominant[i])
        cumulative += rate
        if cumulative >= threshold - 1e-12:
            break
    return PcaResult(features=tuple(features), standardised=standardised, eigenvalues=eigenvalues,
                     contribution=contribution, dominant=dominant, loadings=loadings,
                     selected=tuple(selected), threshold=threshold, n_samples=int(data.shape[0]))


def markdown_table(unscaled: PcaResult, standardised: PcaResult) -> str:
    """Our Table I (both variants) beside the paper's."""
    lines = ["| # | unscaled: dominant feature | eigenvalue | Cr | standardised: dominant feature | eigenvalue | Cr |",
             "|---|---|---|---|---|---|---|"]
    for a, b in zip(unscaled.rows(), standardised.rows(), strict=True):
        lines.append(f"| {a['component']} | {a['dominant_feature']} | {a['eigenvalue']:.4g} | {100 * a['cr']:.2f} % "
                     f"| {b['dominant_feature']} | {b['eigenvalue']:.4g} | {100 * b['cr']:.2f} % |")
    lines += ["", f"Selected (cumulative Cr ≥ {100 * unscaled.threshold:.0f} %): unscaled "
              f"{', '.join(unscaled.selected)}; standardised {', '.join(standardised.selected)}. "
              f"Samples: {unscaled.n_samples}.", "",
              "Paper (Table I):", "", "| feature | eigenvalue | Cr |", "|---|---|---|"]
    lines += [f"| {name} | {value} | {100 * rate:.2f} % |" for name, value, rate in PAPER_TABLE_I]
    return "\n".join(lines) + "\n"
