"""The result of one validation case: table rows and, for plots, the raw series."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class CaseResult:
    case: str
    rows: list = field(default_factory=list)
    series: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(r["passed"] for r in self.rows if r["tolerance"] is not None)

    def add(self, level, n_vertices, quantity, simulated, expected, tolerance=None, order=None,
            error_kind="relative"):
        simulated, expected = float(simulated), float(expected)
        if error_kind == "relative":
            err = abs(simulated - expected) / abs(expected)
        else:
            err = abs(simulated - expected)
        passed = True if tolerance is None else bool(err <= tolerance)
        self.rows.append(dict(case=self.case, level=level, n_vertices=int(n_vertices), quantity=quantity,
                              simulated=simulated, expected=expected, rel_error=err, error_kind=error_kind,
                              order=order, tolerance=tolerance, passed=passed))
