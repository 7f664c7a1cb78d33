"""Command line: parse, call, format, exit code. Computes nothing.

Exit codes: 0 ok, 1 bad input or failure (one line on stderr), 2 usage error."""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from fdi_audit.errors import FdiAuditError

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="Find and recognise faults in input/output logs of dynamic systems.")
state = {"debug": False}


def guarded(fn):
    """Turn errors into one line on stderr and an exit code (a traceback only with --debug)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except FdiAuditError as err:
            if state["debug"]:
                raise
            typer.echo(f"fdi-audit: error: {err}", err=True)
            raise typer.Exit(err.exit_code) from None
        except (typer.Exit, typer.Abort):
            raise
        except KeyboardInterrupt:
            typer.echo("fdi-audit: interrupted", err=True)
            raise typer.Exit(130) from None
        except Exception as err:  # a bug: say so briefly
            if state["debug"]:
                raise
            typer.echo(f"fdi-audit: internal error: {type(err).__name__}: {err} "
                       "(rerun with --debug for the traceback and report it)", err=True)
            raise typer.Exit(1) from None

    return wrapper


@app.callback()
def main_options(debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False):
    """fdi-audit: ARX identification, transition zones and decision-directed clustering
    (Srinivasan & Batur 1994).

    Example: fdi-audit simulate -o run.mcap && fdi-audit analyze run.mcap
    """
    state["debug"] = debug


@app.command()
@guarded
def simulate(
    output: Annotated[Path, typer.Option("-o", "--output", help="Log to write: .csv or .mcap.")],
    schedule: Annotated[str, typer.Option(help="CONDITION:SECONDS,... ; conditions: nominal, "
                                          "no-speed-feedback (a), low-armature-resistance (b), "
                                          "high-friction (c), or overrides like F=0.003 or c+J=6e-4.")]
    = "nominal:30,a:30,b:30,c:30,nominal:30",
    seed: Annotated[int, typer.Option(help="Random seed (PRBS and noise).")] = 0,
    snr: Annotated[Optional[float], typer.Option(help="Measurement noise on y as SNR [dB].")] = None,
    noise_std: Annotated[Optional[float], typer.Option(help="Measurement noise std on y [rad].")] = None,
    equation_noise: Annotated[float, typer.Option(help="White equation-error std [rad].")] = 0.0,
    sample_time: Annotated[float, typer.Option(help="Sampling interval [s].")] = 0.02,
    operating_point: Annotated[float, typer.Option(help="Mean of the PRBS input [rad].")] = 0.0,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="Override a base servo "
                                                      "parameter, e.g. --set La=0.01 (repeatable).")] = None,
):
    """Simulate the paper's DC-motor position servo with faults; write a log plus ground truth.

    Example: fdi-audit simulate --schedule nominal:30,high-friction:30 --snr 40 -o run.csv
    """
    from fdi_audit.logs import write_log, write_truth
    from fdi_audit.sim import ServoParams, parse_schedule, simulate as run
    from fdi_audit.sim.faults import parse_overrides

    base = ServoParams().with_overrides(parse_overrides(set_ or []))
    result = run(parse_schedule(schedule), seed=seed, sample_time=sample_time, snr_db=snr,
                 noise_std=noise_std, equation_noise_std=equation_noise,
                 operating_point=operating_point, base=base)
    write_log(output, result.t, result.u, result.y)
    truth_path = write_truth(output, result.truth)
    typer.echo(f"wrote {output} ({len(result.y)} samples, {len(result.names)} conditions) "
               f"and its ground truth {truth_path}")


@app.command()
@guarded
def analyze(
    logs: Annotated[list[Path], typer.Argument(help="CSV or MCAP logs, analysed in this order.")],
    time: Annotated[str, typer.Option("--time", help="Time column/field; 'none' for no time column.")] = "t",
    time_unit: Annotated[str, typer.Option(help="Unit of the time column: s, ms, us or ns.")] = "s",
    input_: Annotated[str, typer.Option("--input", help="Input column/field u.")] = "u",
    output_: Annotated[str, typer.Option("--output", help="Output column/field y.")] = "y",
    sample_time: Annotated[Optional[float], typer.Option(help="Sample time [s]; rows are taken as uniformly spaced.")] = None,
    config: Annotated[Optional[Path], typer.Option(help="TOML file with [model], [estimator], [detection], [clustering].")] = None,
    preset: Annotated[str, typer.Option(help="Starting configuration: default or paper.")] = "default",
    window: Annotated[Optional[int], typer.Option(help="Window length N [samples].")] = None,
    lags: Annotated[Optional[int], typer.Option(help="Whiteness test lags M.")] = None,
    tests: Annotated[Optional[str], typer.Option(help="Enabled tests, comma separated: whiteness,mean,energy,trace,parameter.")] = None,
    energy_threshold: Annotated[Optional[float], typer.Option(help="aT, absolute (default: from the data).")] = None,
    trace_threshold: Annotated[Optional[float], typer.Option(help="aP, absolute (default: from the data).")] = None,
    na: Annotated[Optional[int], typer.Option(help="ARX output order.")] = None,
    nb: Annotated[Optional[int], typer.Option(help="ARX input order.")] = None,
    nk: Annotated[Optional[int], typer.Option(help="Dead time [samples].")] = None,
    estimator: Annotated[Optional[str], typer.Option(help="Estimator: rls.")] = None,
    p0: Annotated[Optional[float], typer.Option(help="Initial/reset covariance P = p0 I.")] = None,
    forgetting: Annotated[Optional[float], typer.Option(help="Forgetting factor in (0, 1].")] = None,
    accept: Annotated[Optional[float], typer.Option(help="Clustering threshold A on Q.")] = None,
    new: Annotated[Optional[float], typer.Option(help="Clustering threshold B on Q (> A).")] = None,
    registry: Annotated[Optional[str], typer.Option(help="Cluster registry (the persistent registry is not built yet: clusters live for this call).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the fdi-audit/analysis-1 JSON.")] = False,
):
    """Identify, find transition zones and classify every converged stretch of each log.

    Several logs share their clusters, in the order given.

    Example: fdi-audit analyze sample_logs/paper.csv --json
    """
    from fdi_audit.analysis import Selectors, analyze as run
    from fdi_audit.config import load_config
    from fdi_audit.report.json_report import analysis_to_json
    from fdi_audit.report.text import analysis_to_text

    cfg = load_config(config, preset)
    cfg = cfg.with_overrides("model", na=na, nb=nb, nk=nk)
    cfg = cfg.with_overrides("estimator", name=estimator, p0=p0, forgetting=forgetting)
    cfg = cfg.with_overrides("detection", window=window, lags=lags, energy_threshold=energy_threshold,
                             trace_threshold=trace_threshold,
                             tests=None if tests is None else tuple(t.strip() for t in tests.split(",") if t.strip()))
    cfg = cfg.with_overrides("clustering", accept=accept, new=new)
    selectors = Selectors(None if time.lower() == "none" else time, input_, output_, time_unit, sample_time)
    result = run([str(p) for p in logs], cfg, selectors)
    if as_json:
        typer.echo(json.dumps(analysis_to_json(result), indent=2))
    else:
        typer.echo(analysis_to_text(result))


def main() -> None:
    app()


if __name__ == "__main__":
    sys.exit(main())
