"""Retuning after a plant change: identify the new SOPDT model, map it to physical
parameters with the stiffness known, and redesign the LQG (and PID) with the same weights.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..data import Record
from ..ident.identify import identify_sopdt
from ..params import KneeParams, ReducedParams, first_build, reduce
from ..plant import second_order
from .analysis import LoopAnalysis, analyse_loop
from .lqg import LqgDesign, report_lqg
from .pid import PidGains, pid_simc

__all__ = ["Retune", "retune"]


@dataclass(frozen=True)
class Retune:
    """Old and new designs, both analysed on the *identified* plant (with its delay).

    ``identified``: the flat SOPDT/physical values (as ``workbench identify`` gives them);
    ``model``: the identified reduced model the new design uses; ``warnings``: the
    identification's quality gate (a design on a model the workbench cannot stand behind).
    """

    identified: dict
    model: ReducedParams
    old: LqgDesign
    new: LqgDesign
    old_analysis: LoopAnalysis
    new_analysis: LoopAnalysis
    old_pid: PidGains
    new_pid: PidGains
    warnings: tuple[str, ...] = ()


def retune(record: Record, *, spring_n_per_m: float | None = None, stiffness_nm_per_rad: float | None = None,
           old_params: KneeParams | None = None, progress: bool = False) -> Retune:
    """Identify ``record`` (open-loop, current -> LVDT) and redesign against ``old_params`` (default: first build).

    ``progress`` shows a bar on stderr over the stages (the SOPDT fit is the long one).
    """
    from tqdm import tqdm

    if (spring_n_per_m is None) == (stiffness_nm_per_rad is None):
        raise ValueError("give exactly one of spring_n_per_m and stiffness_nm_per_rad")
    old_params = old_params or first_build()
    with tqdm(total=3, desc="retune: SOPDT fit", unit="stage", disable=not progress, leave=False) as bar:
        ident = identify_sopdt(record, spring_n_per_m=spring_n_per_m, stiffness_nm_per_rad=stiffness_nm_per_rad,
                               params=old_params)
        bar.set_description("retune: LQG design")
        bar.update()
        _, phys = ident.fitted
        model = phys.reduced()
        old = report_lqg(reduce(old_params))
        new = report_lqg(model)
        plant = second_order(model)
        bar.set_description("retune: loop analysis")
        bar.update()
        result = Retune(
            identified=ident.values, model=model, old=old, new=new,
            old_analysis=analyse_loop(plant, old.controller_ss(), delay_s=model.delay_s),
            new_analysis=analyse_loop(plant, new.controller_ss(), delay_s=model.delay_s),
            old_pid=pid_simc(reduce(old_params).sopdt()), new_pid=pid_simc(model.sopdt()),
            warnings=ident.warnings,
        )
        bar.update()
    return result
