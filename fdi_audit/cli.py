"""Command line: parse, call, format, exit code. Computes nothing.

Exit codes: 0 ok, 1 bad input or failure (one line on stderr), 2 usage error."""

from __future__ import annotations

import functools
import inspect
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Optional

import typer

from fdi_audit.errors import ConfigError, FdiAuditError, LogWriteError

# rich_markup_mode=None: plain help text, so "[s]" and "[name=servo]" are not taken as markup
app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  rich_markup_mode=None, help="Find and recognise faults in input/output logs of dynamic systems.")
state = {"debug": False}
DebugOption = Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")]

RegistryOption = Annotated[Optional[str], typer.Option(
    "--registry", envvar="FDI_AUDIT_REGISTRY",
    help="Registry file or SQLAlchemy URL (sqlite:// = throwaway, in memory). "
         "Default: ./fdi-registry.sqlite.")]


# the log selectors and configuration options shared by analyze and calibrate
TimeOption = Annotated[str, typer.Option("--time", help="Time column/field (MCAP: log_time, header = header.stamp, publish_time or TOPIC:FIELD); 'none' for no time column.")]
TimeUnitOption = Annotated[str, typer.Option(help="Unit of the time column: s, ms, us or ns.")]
InputOption = Annotated[str, typer.Option("--input", help="Input column/field u; MCAP: TOPIC:FIELD, e.g. /cmd:data (see `fdi-audit inspect`).")]
OutputOption = Annotated[str, typer.Option("--output", help="Output column/field y, e.g. /joint_states:position[name=servo].")]
SampleTimeOption = Annotated[Optional[float], typer.Option(help="Sample time [s]; rows are taken as uniformly spaced.")]
ConfigOption = Annotated[Optional[Path], typer.Option(help="TOML file with [model], [estimator], [detection], [clustering], [segmentation].")]
StartPresetOption = Annotated[str, typer.Option(help="Starting configuration: default or paper.")]
CausalOption = Annotated[bool, typer.Option("--causal", help="One causal pass, as an online monitor (the paper; --preset paper too): no change points located from both sides, the start-up zone left as it is.")]


def model_auto(model: str | None, fixed_by: list[str]) -> bool | None:
    """[model] auto from --model (auto, fixed or None = as configured); --na/--nb/--nk
    (``fixed_by``: the ones given) fix the structure, so they go with --model fixed only."""
    if model not in (None, "auto", "fixed"):
        raise ConfigError(f"unknown --model {model!r}; choose auto (from the data) or fixed (--na, --nb, --nk)")
    if model == "auto" and fixed_by:
        raise ConfigError(f"{', '.join(fixed_by)} fix the model structure and --model auto chooses it; "
                          "pass one or the other")
    return True if model == "auto" else False if model == "fixed" or fixed_by else None


def selectors_of(time: str, input_: str, output_: str, time_unit: str, sample_time: float | None):
    from fdi_audit.analysis import Selectors

    return Selectors(None if time.lower() == "none" else time, input_, output_, time_unit, sample_time)


def check_outputs(plot: Path | None = None, annotate: Path | None = None, html: Path | None = None,
                  plot_option: str = "--plot") -> None:
    """Refuse output paths that cannot be written before anything runs: a directory, a
    missing directory, an image format matplotlib does not know (it would otherwise add
    .png to a name without a suffix, or fail after the analysis)."""
    for option, path in ((plot_option, plot), ("--annotate", annotate), ("--html", html)):
        if path is None:
            continue
        if path.is_dir():
            raise LogWriteError(f"{option} {path} is a directory; pass a file name in it")
        folder = path.absolute().parent
        if not folder.is_dir():
            raise LogWriteError(f"{option} {path}: the directory {folder} does not exist; create it first")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise LogWriteError(f"{option} {path}: cannot write in {folder} (permission denied); pass a writable path")
    if plot is not None:
        try:
            from matplotlib.backend_bases import FigureCanvasBase
        except ImportError:
            return  # preflight and plot say how to install it
        formats = FigureCanvasBase.get_supported_filetypes()
        if plot.suffix[1:].lower() not in formats:
            raise LogWriteError(f"{plot_option} {plot}: unknown image format {plot.suffix or '(no suffix)'}; "
                                f"name it .png, .svg or .pdf (or .{', .'.join(sorted(set(formats) - {'png', 'svg', 'pdf'}))})")


def with_options(cfg, options: dict[str, dict], **typed):
    """``cfg`` with the command line's settings (section -> field -> value, None = not given)
    applied at once; a ConfigError names the options, as typed (``typed``: field -> text)."""
    flag = {"name": "estimator", "auto": "model"}
    given = [typed[k] if k == "two_sided" else f"--{flag.get(k, k.replace('_', '-'))} {typed.get(k, v)}"
             for values in options.values() for k, v in values.items() if v is not None]
    return cfg.with_settings(options, source=" ".join(given) or None)


def unwrapped_examples(doc: str | None) -> str | None:
    """``doc`` with its 'Example:' paragraphs marked (click's \\b) to be printed as written:
    rewrapped, a command would break at a hyphen (run-\\nannotated.mcap)."""
    if not doc:
        return doc
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join("\b\n" + p if p.startswith("Example") else p for p in paragraphs)


def guarded(fn):
    """Turn errors into one line on stderr and an exit code (a traceback only with --debug).
    The command also takes ``--debug`` itself, as ``fdi-audit --debug COMMAND`` does."""

    @functools.wraps(fn)
    def wrapper(*args, debug: bool = False, **kwargs):
        state["debug"] = state["debug"] or debug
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
        except BrokenPipeError:  # stdout closed early (`| head`): stop quietly, as a Unix tool does
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise typer.Exit(141) from None
        except Exception as err:  # a bug: say so briefly
            if state["debug"]:
                raise
            typer.echo(f"fdi-audit: internal error: {type(err).__name__}: {err} "
                       "(rerun with --debug for the traceback and report it)", err=True)
            raise typer.Exit(1) from None

    wrapper.__doc__ = unwrapped_examples(fn.__doc__)
    signature = inspect.signature(fn, eval_str=True)
    wrapper.__signature__ = signature.replace(parameters=[*signature.parameters.values(), inspect.Parameter(
        "debug", inspect.Parameter.KEYWORD_ONLY, default=False, annotation=DebugOption)])
    wrapper.__annotations__ = {**fn.__annotations__, "debug": DebugOption}
    return wrapper


@app.callback()
def main_options(debug: DebugOption = False):
    """fdi-audit: ARX identification, transition zones and decision-directed clustering
    (Srinivasan & Batur 1994).

    Example: fdi-audit simulate -o run.mcap && fdi-audit analyze run.mcap
    """
    state["debug"] = debug


#: each plant's schedule when --schedule is not given: every fault once, between nominals
DEFAULT_SCHEDULES = {"servo": "nominal:30,a:30,b:30,c:30,nominal:30",
                     "msd": "nominal:30,spring-loss:30,added-damping:30,payload:30,nominal:30"}


@app.command()
@guarded
def simulate(
    output: Annotated[Path, typer.Option("-o", "--output", help="Log to write: .csv or .mcap.")],
    schedule: Annotated[Optional[str], typer.Option(help="CONDITION:SECONDS,... ; servo conditions: nominal, "
                                          "no-speed-feedback (a), low-armature-resistance (b), "
                                          "high-friction (c); msd: nominal, spring-loss, added-damping, "
                                          "payload; or overrides like F=0.003 or c+J=6e-4. CONDITION@hold holds the input, "
                                          "CONDITION@sine=PERIOD drives one sinusoid (e.g. nominal@hold:10). "
                                          f"Default: servo {DEFAULT_SCHEDULES['servo']}; msd {DEFAULT_SCHEDULES['msd']}.")]
    = None,
    plant: Annotated[str, typer.Option(help="servo (the paper's) or msd (mass-spring-damper).")] = "servo",
    seed: Annotated[int, typer.Option(help="Random seed (PRBS and noise).")] = 0,
    snr: Annotated[Optional[float], typer.Option(help="Measurement noise on y as SNR [dB].")] = None,
    noise_std: Annotated[Optional[float], typer.Option(help="Measurement noise std on y.")] = None,
    equation_noise: Annotated[float, typer.Option(help="White equation-error std.")] = 0.0,
    sample_time: Annotated[Optional[float], typer.Option(help="Sampling interval [s] (servo 0.02, msd 0.05).")] = None,
    operating_point: Annotated[float, typer.Option(help="Mean of the PRBS input.")] = 0.0,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="Override a base plant "
                                                      "parameter, e.g. --set La=0.01 (repeatable).")] = None,
    realistic: Annotated[bool, typer.Option("--realistic", help="Continuous-time plant with armature "
                                            "inductance (msd: actuator lag), drive saturation, Coulomb "
                                            "friction and an encoder, an operational command and a real "
                                            "clock (parameters: Ra La Km J F Tc K2 K3 Vmax counts; msd: "
                                            "m c k tau Fc Fmax counts).")] = False,
    command: Annotated[Optional[str], typer.Option(help="With --realistic: prbs, steps, ramps, sweep or "
                                                   "mixed (default).")] = None,
    jitter: Annotated[Optional[float], typer.Option(help="With --realistic: clock jitter std as a fraction "
                                                    "of the sample time (default 0.01).")] = None,
    drop: Annotated[Optional[float], typer.Option(help="With --realistic: probability a sample is dropped "
                                                  "(default 0.003).")] = None,
    random_plant: Annotated[bool, typer.Option("--random-plant", help="With --realistic: draw the plant's "
                                               "parameters from the seed; without --schedule also three "
                                               "faults (a parameter times 0.3-0.7 or 1.5-5), 40 s each.")] = False,
    internal_rate: Annotated[int, typer.Option(help="With --realistic: integration steps per sample "
                                               "(>= 20).")] = 50,
):
    """Simulate a plant with faults (default: the paper's DC-motor position servo); write a
    log plus ground truth.

    Example: fdi-audit simulate --schedule nominal:30,high-friction:30 --snr 40 -o run.csv

    Shaped like a real recording: fdi-audit simulate --realistic --random-plant --snr 40 -o run.mcap
    (a schedule may scale a parameter: nominal:40,J*2:40).
    """
    from fdi_audit.logs import write_log, write_truth

    if realistic:
        result = simulate_realistic_log(plant, schedule, seed, snr, noise_std, equation_noise, sample_time,
                                        operating_point, set_, command, jitter, drop, random_plant, internal_rate)
    else:
        given = [name for name, value in [("--command", command), ("--jitter", jitter), ("--drop", drop),
                                          ("--random-plant", random_plant or None),
                                          ("--internal-rate", None if internal_rate == 50 else internal_rate)]
                 if value is not None]
        if given:
            raise ConfigError(f"{given[0]} needs --realistic (the continuous-time simulator); add --realistic")
        result = simulate_linear_log(plant, schedule, seed, snr, noise_std, equation_noise, sample_time,
                                     operating_point, set_)
    write_log(output, result.t, result.u, result.y)
    truth_path = write_truth(output, result.truth)
    typer.echo(f"wrote {output} ({len(result.y)} samples, {len(result.names)} conditions) "
               f"and its ground truth {truth_path}")


def simulate_linear_log(plant, schedule, seed, snr, noise_std, equation_noise, sample_time, operating_point, set_):
    """The exact-discretisation simulator (the paper's set-up)."""
    from fdi_audit.sim import get_plant, parse_schedule, simulate as run
    from fdi_audit.sim.faults import parse_overrides

    chosen = get_plant(plant)
    base = chosen.params.with_overrides(parse_overrides(set_ or [], chosen))
    conditions = parse_schedule(DEFAULT_SCHEDULES.get(chosen.name, "nominal:30") if schedule is None else schedule,
                                chosen)
    return run(conditions, seed=seed, sample_time=chosen.sample_time if sample_time is None else sample_time,
               snr_db=snr, noise_std=noise_std, equation_noise_std=equation_noise,
               operating_point=operating_point, base=base)


def simulate_realistic_log(plant, schedule, seed, snr, noise_std, equation_noise, sample_time, operating_point,
                           set_, command, jitter, drop, random_plant, internal_rate):
    """The continuous-time simulator (``fdi_audit.sim.realistic``)."""
    from fdi_audit.sim import parse_schedule
    from fdi_audit.sim.faults import parse_overrides
    from fdi_audit.sim.realistic import random_setup, real_plant, simulate_realistic

    if equation_noise:
        raise ConfigError("--equation-noise is for the linear simulator; --realistic has no ARX "
                          "equation to add it to (use --snr)")
    chosen = real_plant(plant)
    ts = chosen.sample_time if sample_time is None else sample_time
    drawn = None
    if random_plant:
        if seed < 0:
            raise ConfigError(f"--seed {seed}: pass a whole number >= 0")
        base, drawn = random_setup(chosen.name, seed, 40.0, ts)
        chosen = real_plant(plant, base)
    base = chosen.params.with_overrides(parse_overrides(set_ or [], chosen))
    chosen = real_plant(plant, base)
    if schedule is not None:
        conditions = parse_schedule(schedule, chosen)
    elif drawn is not None:
        conditions = drawn
    else:
        conditions = parse_schedule(DEFAULT_SCHEDULES.get(chosen.name, "nominal:30"), chosen)
    return simulate_realistic(conditions, seed=seed, sample_time=ts, snr_db=snr, noise_std=noise_std,
                              operating_point=operating_point, command=command or "mixed",
                              jitter=0.01 if jitter is None else jitter, drop=0.003 if drop is None else drop,
                              internal_rate=internal_rate, base=base)


@app.command()
@guarded
def analyze(
    logs: Annotated[list[Path], typer.Argument(help="CSV or MCAP logs, analysed in this order.")],
    time: TimeOption = "t",
    time_unit: TimeUnitOption = "s",
    input_: InputOption = "u",
    output_: OutputOption = "y",
    sample_time: SampleTimeOption = None,
    config: ConfigOption = None,
    preset: StartPresetOption = "default",
    window: Annotated[Optional[int], typer.Option(help="Window length N [samples].")] = None,
    lags: Annotated[Optional[int], typer.Option(help="Whiteness test lags M.")] = None,
    tests: Annotated[Optional[str], typer.Option(help="Enabled tests, comma separated: whiteness,mean,energy,trace,parameter.")] = None,
    energy_threshold: Annotated[Optional[float], typer.Option(help="aT, absolute (default: from the data).")] = None,
    trace_threshold: Annotated[Optional[float], typer.Option(help="aP, absolute (default: from the data).")] = None,
    na: Annotated[Optional[int], typer.Option(help="ARX output order.")] = None,
    nb: Annotated[Optional[int], typer.Option(help="ARX input order.")] = None,
    nk: Annotated[Optional[int], typer.Option(help="Dead time [samples].")] = None,
    model: Annotated[Optional[str], typer.Option("--model", help="auto: choose (na, nb, nk) from the first 8 windows of the first log (cross-validated simulation error; a registry system keeps the structure it has); fixed: --na/--nb/--nk or the config's (default: the config's [model] auto, false in the presets).")] = None,
    estimator: Annotated[Optional[str], typer.Option(help="Estimator: auto (default), rls (the paper), els (ARMAX), iv, sriv, kalman.")] = None,
    p0: Annotated[Optional[float], typer.Option(help="Initial/reset covariance P = p0 I.")] = None,
    forgetting: Annotated[Optional[float], typer.Option(help="Forgetting factor in (0, 1].")] = None,
    accept: Annotated[Optional[float], typer.Option(help="Clustering threshold A on Q.")] = None,
    new: Annotated[Optional[float], typer.Option(help="Clustering threshold B on Q (> A).")] = None,
    registry: RegistryOption = None,
    system: Annotated[str, typer.Option(help="System the logs belong to; clusters of different systems are never compared.")] = "default",
    force: Annotated[bool, typer.Option("--force", help="Re-analyse logs already in the registry: their old patterns are taken out of their clusters and the run is replaced.")] = False,
    fail_on_new: Annotated[bool, typer.Option("--fail-on-new", help="Exit 3 if a converged segment is in a new or unlabelled cluster.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the fdi-audit/analysis-1 JSON.")] = False,
    plot: Annotated[Optional[Path], typer.Option("--plot", help="Write a PNG: residual energy, parameter test, decisions, parameters, cluster ellipses (needs the plot extra).")] = None,
    annotate: Annotated[Optional[Path], typer.Option("--annotate", help="Write an MCAP: the input log plus channels for parameters, residuals, zones, decisions and foxglove.Log events.")] = None,
    pair: Annotated[Optional[str], typer.Option(help="Two parameters for the cluster ellipses in --plot, e.g. a1,a2.")] = None,
    causal: CausalOption = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors (and --json).")] = False,
):
    """Identify, find transition zones and classify every converged stretch of each log.

    Several logs share their clusters, in the order given; the clusters persist in the
    registry, so a condition learned (and labelled) once is recognised in later logs.
    A log analysed before (same sha256) reports its stored run unless --force.

    Example: fdi-audit analyze sample_logs/paper.csv --system bench-servo --json

    Example: fdi-audit analyze run.mcap --plot run.png --annotate run-annotated.mcap
    """
    check_outputs(plot=plot, annotate=annotate)
    from fdi_audit.config import load_config
    from fdi_audit.report.outputs import preflight

    fixed_by = [f"--{k}" for k, v in (("na", na), ("nb", nb), ("nk", nk)) if v is not None]
    options = {"model": {"na": na, "nb": nb, "nk": nk, "auto": model_auto(model, fixed_by)},
               "estimator": {"name": estimator, "p0": p0, "forgetting": forgetting},
               "detection": {"window": window, "lags": lags, "energy_threshold": energy_threshold,
                             "trace_threshold": trace_threshold,
                             "tests": None if tests is None else tuple(t.strip() for t in tests.split(",") if t.strip())},
               "clustering": {"accept": accept, "new": new},
               "segmentation": {"two_sided": False if causal else None}}
    cfg = with_options(load_config(config, preset), options, estimator=estimator, tests=tests, auto=model or "fixed",
                       two_sided="--causal")
    selectors = selectors_of(time, input_, output_, time_unit, sample_time)
    preflight(logs, cfg, plot=plot, annotate=annotate, pair=pair)
    from fdi_audit.api import analyze as analyze_logs
    from fdi_audit.registry import Registry
    from fdi_audit.report.json_report import analysis_to_json
    from fdi_audit.report.outputs import write_with_progress
    from fdi_audit.report.tables import cluster_seen, console, log_callback, print_summary, progress_bar

    with progress_bar(quiet) as bar, Registry(registry) as reg:
        result = analyze_logs(logs, cfg, registry=reg, system=system, force=force, **asdict(selectors),
                              keep_samples=plot is not None or annotate is not None,
                              trace_every=None if plot is not None or annotate is not None else 0,
                              progress=log_callback(bar, len(logs)))
    for r in result.logs if not quiet else []:
        for w in r.log.warnings:
            typer.echo(f"fdi-audit: warning: {w}", err=True)
    write_with_progress(result, quiet, plot=plot, annotate=annotate, pair=pair)
    if as_json:
        typer.echo(json.dumps(analysis_to_json(result), indent=2))
    elif not quiet:
        print_summary(result, console(), cluster_seen(registry))
    if fail_on_new and result.has_new_or_unlabelled():
        typer.echo("fdi-audit: a converged segment is in a new or unlabelled cluster (--fail-on-new)", err=True)
        raise typer.Exit(3)


@app.command()
@guarded
def audit(
    paths: Annotated[list[Path], typer.Argument(help="Log files, folders (searched for .csv, .tsv and .mcap at any depth) or glob patterns.")],
    scheduler: Annotated[Optional[str], typer.Option(help="Dask scheduler address, e.g. tcp://host:8786, or local to start a LocalCluster (needs the fleet extra). Default: every log in this process.")] = None,
    workers: Annotated[Optional[int], typer.Option(min=1, help="Worker processes of --scheduler local (default: one a core).")] = None,
    time: TimeOption = "t",
    time_unit: TimeUnitOption = "s",
    input_: InputOption = "u",
    output_: OutputOption = "y",
    sample_time: SampleTimeOption = None,
    config: ConfigOption = None,
    preset: StartPresetOption = "default",
    registry: RegistryOption = None,
    system: Annotated[str, typer.Option(help="System the logs belong to.")] = "default",
    force: Annotated[bool, typer.Option("--force", help="Re-analyse logs already in the registry (their runs are replaced).")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print progress and the summary as JSON lines.")] = False,
    causal: CausalOption = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors (and --json).")] = False,
):
    """Audit a fleet's logs: stage 1 of each log as a task (on a Dask cluster with
    --scheduler), clustering into the registry in the order of the logs' start times, then
    paths, so the registry ends as a sequential analyze of them in that order leaves it.

    Logs already stored (same sha256) are skipped, so an interrupted audit run again
    resumes. A log that fails is reported with its reason and the rest goes on; the exit
    code is then 1.

    Example: fdi-audit audit recordings/ --scheduler local --registry fleet.sqlite

    Example: fdi-audit audit 'robots/**/*.mcap' --scheduler tcp://dask:8786 --registry postgresql+psycopg://fdi@db/fdi --json
    """
    from fdi_audit.config import load_config
    from fdi_audit.fleet import audit as audit_logs
    from fdi_audit.report.audit_view import AuditBar, print_audit_summary, progress_json, summary_json
    from fdi_audit.report.tables import console

    cfg = load_config(config, preset).with_overrides("segmentation", two_sided=False if causal else None)
    selectors = selectors_of(time, input_, output_, time_unit, sample_time)
    emit = (lambda p: typer.echo(json.dumps(progress_json(p)))) if as_json else None
    with AuditBar(quiet or as_json) as bar:
        result = audit_logs(paths, cfg, registry=registry, system=system, scheduler=scheduler, workers=workers,
                            force=force, progress=emit or bar, **asdict(selectors))
    if as_json:
        typer.echo(json.dumps(summary_json(result)))
    elif not quiet:
        print_audit_summary(result, console())
    for o in result.failed:
        typer.echo(f"fdi-audit: failed: {o.path}: {o.reason}", err=True)
    if result.failed:
        raise typer.Exit(1)


@app.command("inspect")
@guarded
def inspect_(
    log: Annotated[Path, typer.Argument(help="CSV or MCAP log.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
):
    """List a log's channels or columns, message counts and rates, its numeric fields with
    the selector that picks each, and its time span.

    Example: fdi-audit inspect bag.mcap, then fdi-audit analyze bag.mcap
    --input /cmd:data --output /joint_states:position[name=servo]
    """
    from fdi_audit.logs import format_inspect, inspect_log

    doc = inspect_log(log)
    typer.echo(json.dumps(doc, indent=2) if as_json else format_inspect(doc))
    for w in doc["warnings"]:
        typer.echo(f"fdi-audit: warning: {w}", err=True)


@app.command()
@guarded
def calibrate(
    log: Annotated[Path, typer.Argument(help="CSV or MCAP log.")],
    time: TimeOption = "t",
    time_unit: TimeUnitOption = "s",
    input_: InputOption = "u",
    output_: OutputOption = "y",
    sample_time: SampleTimeOption = None,
    config: ConfigOption = None,
    preset: StartPresetOption = "default",
    estimator: Annotated[Optional[str], typer.Option(help="Pin the estimator (rls, els, iv, sriv, kalman) instead of choosing it from the noise structure.")] = None,
    model: Annotated[str, typer.Option("--model", help="auto: propose (na, nb, nk) from the first 8 windows and calibrate with it (--write pins it); fixed: keep the configured structure.")] = "auto",
    write: Annotated[Optional[Path], typer.Option("--write", help="Write the calibrated config as TOML.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the calibration as JSON.")] = False,
):
    """Show what the default derives from a log: the model structure (na, nb, nk, proposed
    from the first 8 windows), noise structure and estimator, model, noise variance, the
    thresholds in the log's units, excitation, a window of six time constants (the paper's
    rule). --write pins it as a config for analyze --config.

    Example: fdi-audit calibrate run.csv --write fdi.toml && fdi-audit analyze run.csv --config fdi.toml
    """
    from fdi_audit.analysis import read_logs
    from fdi_audit.stage1.calibration import calibrate as run, calibrated_config_toml
    from fdi_audit.config import load_config

    model_auto(model, [])
    cfg = with_options(load_config(config, preset), {"estimator": {"name": estimator}}, estimator=estimator)
    data = read_logs([str(log)], selectors_of(time, input_, output_, time_unit, sample_time))[0]
    report = run(data.u, data.y, data.sample_time, cfg, choose=model == "auto")
    if report["model"]["warning"]:
        typer.echo(f"fdi-audit: warning: {report['model']['warning']}", err=True)
    if write is not None:
        from fdi_audit.logs.output_file import replaced_whole

        with replaced_whole(write, "w", "pass a writable --write path") as f:
            f.write(calibrated_config_toml(report, cfg))
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    t = report["thresholds"]
    typer.echo(f"{log}: {len(data.y)} samples, sample time {data.sample_time:g} s")
    typer.echo(f"  model: {model_line(report['model'], cfg.model)}")
    chosen = "; configured" if cfg.estimator.name != "auto" else " ->"
    typer.echo(f"  noise: {report['noise']}{chosen} estimator {report['estimator']}; "
               f"noise variance {report['noise_variance']:.4g}")
    typer.echo("  theta: [" + " ".join(f"{v:+.4f}" for v in report["theta"]) + "]")
    typer.echo(f"  slowest time constant {report['slowest_time_constant_s']:.4g} s; "
               f"6 of them = window {report['suggested_window']} (configured: {cfg.detection.window})")
    e = report["excitation"]
    spans = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in e["unexcited_s"]) or "none"
    typer.echo(f"  excitation: weakest direction worst {e['worst_information'] or 0:.3g} samples' worth "
               f"(unexcited below {e['threshold']:g}); unexcited windows {e['unexcited_windows']} "
               f"of {e['windows']}: {spans}")
    typer.echo(f"  thresholds: A = {t['accept_A']:.4g}, B = {t['new_B']:.4g}, parameter F = "
               + ", ".join(f"{v:.4g}" for v in t["parameter_F"])
               + f", energy aT = {t['energy_aT']:.4g}, trace aP = {t['trace_aP'] or float('nan'):.4g}")
    if write is not None:
        typer.echo(f"  wrote {write}")


def model_line(model: dict, configured) -> str:
    """The calibrate summary's model line: the structure, where from, the runner-up."""
    arx = f"ARX({model['na']}, {model['nb']}, {model['nk']})"
    was = f"ARX({configured.na}, {configured.nb}, {configured.nk})"
    if model["source"] != "data":
        return f"{arx} as configured" + ("" if model["warning"] is None else " (not chosen: see the warning)")
    c = model["choice"]
    s = c["stretch"]
    rest = [t for t in c["table"][1:] if t["score"] is not None]
    best = c["table"][0]["score"]
    runner = "" if not rest or not best else (f"; next ARX({rest[0]['na']}, {rest[0]['nb']}, {rest[0]['nk']}) "
                                              f"at {rest[0]['score'] / best:.3g} x its score")
    return (f"{arx} proposed from samples {s['start']}..{s['end']} ({s['t_start']:.3g}-{s['t_end']:.3g} s) by "
            f"{c['criterion']}{runner} (configured: {was})")


AgainstOption = Annotated[Optional[int], typer.Option(
    "--against", metavar="ID", help="Reference cluster for the changes (default: the one labelled nominal).")]
PlantOption = Annotated[Optional[str], typer.Option(
    help="The system's physical structure for the diagnosis hint: servo or msd (built-in plants, their "
         "default parameters as the nominal values).")]


def cluster_meanings(registry, only, against, plant) -> dict[int, dict]:
    """``meaning.assemble.system_meanings`` of the registry's clusters (or of ``only``)."""
    from fdi_audit.meaning import known_plant
    from fdi_audit.meaning.assemble import system_meanings
    from fdi_audit.registry.service import system_clusters

    _, systems = system_clusters(registry)
    return system_meanings(systems, only, against, None if plant is None else known_plant(plant))


def suggestion_text(registry, cluster_id, against, plant) -> str:
    """label --suggest: the changes against the reference and, with a plant, the hint."""
    from fdi_audit.meaning.assemble import check_suggestion
    from fdi_audit.meaning.text import suggestion_lines

    m = check_suggestion(cluster_meanings(registry, cluster_id, against, plant)[cluster_id], cluster_id)
    return "\n".join(suggestion_lines(m, cluster_id))


@app.command()
@guarded
def clusters(
    registry: RegistryOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    against: AgainstOption = None,
    plant: PlantOption = None,
):
    """List the clusters the registry has learned (--json: with each one's continuous-time
    model, its changes against the nominal cluster and, with --plant, the diagnosis hint).

    Example: fdi-audit clusters --registry bench.sqlite --json
    """
    from fdi_audit.registry.service import list_clusters
    from fdi_audit.registry.text import clusters_table

    display, rows = list_clusters(registry)
    if as_json:
        meanings = cluster_meanings(registry, None, against, plant)
        rows = [r | meanings.get(r["id"], {}) for r in rows]
    typer.echo(json.dumps({"registry": display, "clusters": rows}, indent=2) if as_json
               else clusters_table(display, rows))


@app.command()
@guarded
def show(
    cluster_id: Annotated[int, typer.Argument(metavar="ID", help="Cluster id (see `fdi-audit clusters`).")],
    registry: RegistryOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    against: AgainstOption = None,
    plant: PlantOption = None,
):
    """Show one cluster: parameters, covariance, the runs and segments where it was seen,
    its continuous-time model (poles, damping, DC gain, bandwidth, step figures with 95 %
    intervals), the changes against the nominal cluster (or --against ID) and, with
    --plant, which physical parameter change explains it.

    Example: fdi-audit show 2 --plant servo
    """
    from fdi_audit.meaning.text import meaning_lines
    from fdi_audit.registry.service import show_cluster
    from fdi_audit.registry.text import cluster_text

    detail = show_cluster(registry, cluster_id)
    meaning = cluster_meanings(registry, cluster_id, against, plant)[cluster_id]
    typer.echo(json.dumps(detail | meaning, indent=2) if as_json
               else "\n".join([cluster_text(detail), *meaning_lines(meaning)]))


@app.command()
@guarded
def label(
    cluster_id: Annotated[int, typer.Argument(metavar="ID", help="Cluster id.")],
    text: Annotated[Optional[str], typer.Argument(help="The physical meaning, e.g. \"increased friction\".")] = None,
    clear: Annotated[bool, typer.Option("--clear", help="Remove the label.")] = False,
    registry: RegistryOption = None,
    suggest: Annotated[bool, typer.Option("--suggest", help="Print what changed against the nominal cluster "
                                          "and, with --plant, the ranked physical explanations; label nothing.")] = False,
    against: AgainstOption = None,
    plant: PlantOption = None,
):
    """Attach the physical meaning to a cluster (or remove it with --clear; --suggest
    proposes one).

    Example: fdi-audit label 2 --suggest --plant servo, then fdi-audit label 2 "increased bearing friction"
    """
    from fdi_audit.errors import RegistryError
    from fdi_audit.registry.service import label_cluster

    if suggest:
        if clear or text is not None:
            raise RegistryError("--suggest labels nothing; pass it without TEXT or --clear")
        typer.echo(suggestion_text(registry, cluster_id, against, plant))
        return
    if clear == (text is not None):
        raise RegistryError("pass either a label TEXT or --clear, e.g. fdi-audit label 2 \"high friction\"")
    row = label_cluster(registry, cluster_id, None if clear else text)
    typer.echo(f"cluster {row['id']}: " + (f"label {row['label']!r}" if row["label"] else "label cleared"))


@app.command()
@guarded
def forget(
    cluster_id: Annotated[int, typer.Argument(metavar="ID", help="Cluster id.")],
    registry: RegistryOption = None,
):
    """Delete a cluster; segments that were in it keep their place with no cluster.

    Example: fdi-audit forget 3
    """
    from fdi_audit.registry.service import forget_cluster

    row = forget_cluster(registry, cluster_id)
    typer.echo(f"forgot cluster {row['id']} ({row['label'] or 'no label'}, {row['count']} patterns)")


@app.command()
@guarded
def merge(
    keep: Annotated[int, typer.Argument(metavar="ID", help="Cluster that stays.")],
    other: Annotated[int, typer.Argument(metavar="ID2", help="Cluster merged into it and removed.")],
    registry: RegistryOption = None,
):
    """Merge cluster ID2 into ID: counts add, mean and covariance are pooled (within + between).

    Example: fdi-audit merge 2 5
    """
    from fdi_audit.registry.service import merge_clusters

    row = merge_clusters(registry, keep, other)
    typer.echo(f"merged cluster {other} into {row['id']} ({row['label'] or 'no label'}, {row['count']} patterns)")


@app.command()
@guarded
def runs(registry: RegistryOption = None,
         as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False):
    """List the analysed logs (runs) in the registry.

    Example: fdi-audit runs --registry bench.sqlite
    """
    from fdi_audit.registry.service import list_runs
    from fdi_audit.registry.text import runs_table

    display, rows = list_runs(registry)
    typer.echo(json.dumps({"registry": display, "runs": rows}, indent=2) if as_json else runs_table(display, rows))


RunArgument = Annotated[str, typer.Argument(metavar="RUN", help="Registry run id (see `fdi-audit runs`), or a log file to analyse afresh without the registry.")]
PresetOption = Annotated[str, typer.Option(help="Configuration when RUN is a log file: default or paper.")]


@app.command()
@guarded
def plot(
    run_or_log: RunArgument,
    output: Annotated[Path, typer.Option("-o", "--output", help="Image to write (.png; .svg, .pdf work too).")],
    figure: Annotated[str, typer.Option(help="overview, residuals (paper Figs 3-5), parameters, ellipses (Fig 1), or the clusters' "
                                                 "continuous-time models overlaid: bode or step.")] = "overview",
    pair: Annotated[Optional[str], typer.Option(help="Two parameters for the ellipses, e.g. a1,b1.")] = None,
    preset: PresetOption = "default",
    registry: RegistryOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
):
    """Plot a run: residual energy and decisions (paper Figs 3-5), parameter trajectories with
    cluster means, clusters as confidence ellipses (Fig 1).

    Example: fdi-audit plot 3 --figure residuals -o run3.png
    """
    from fdi_audit.report.outputs import FIGURES, write_with_progress
    from fdi_audit.report.runs import load

    if figure not in FIGURES:
        raise ConfigError(f"unknown --figure {figure!r}; choose from {', '.join(FIGURES)}")
    check_outputs(plot=output, plot_option="-o")
    result, views = load(run_or_log, registry, preset)
    write_with_progress(result, quiet, views=views, plot=output, pair=pair, kind=figure)


@app.command()
@guarded
def report(
    run_or_log: RunArgument,
    html: Annotated[Path, typer.Option("--html", help="Self-contained HTML page to write.")],
    pair: Annotated[Optional[str], typer.Option(help="Two parameters for the ellipses, e.g. a1,a2.")] = None,
    preset: PresetOption = "default",
    registry: RegistryOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
):
    """Write one self-contained HTML page for a run (plots embedded, segment and cluster
    tables, configuration) to attach to a ticket.

    Example: fdi-audit report 3 --html run3.html
    """
    from fdi_audit.report.outputs import write_with_progress
    from fdi_audit.report.runs import load

    check_outputs(html=html)
    result, views = load(run_or_log, registry, preset)
    write_with_progress(result, quiet, views=views, html=html, pair=pair)


@app.command("export")
@guarded
def export_(file: Annotated[Path, typer.Argument(metavar="FILE.json", help="File to write.")],
            registry: RegistryOption = None):
    """Write the whole registry (systems, clusters, runs, segments) to a JSON file.

    Example: fdi-audit export bench-registry.json
    """
    from fdi_audit.registry.service import export_registry

    data = export_registry(registry, file)
    n = sum(len(s["clusters"]) for s in data["systems"])
    typer.echo(f"wrote {file} ({len(data['systems'])} systems, {n} clusters)")


@app.command("import")
@guarded
def import_(file: Annotated[Path, typer.Argument(metavar="FILE.json", help="File made by `fdi-audit export`.")],
            registry: RegistryOption = None):
    """Add an exported registry to this one (clusters get new ids; known runs are skipped).

    Example: fdi-audit import bench-registry.json --registry laptop.sqlite
    """
    from fdi_audit.registry.service import import_registry

    mapping = import_registry(registry, file)
    moved = ", ".join(f"{a}->{b}" for a, b in mapping.items()) or "none"
    typer.echo(f"imported {len(mapping)} clusters from {file} (ids {moved})")


db_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Registry schema: upgrade, current revision.")
app.add_typer(db_app, name="db")


@db_app.command("upgrade")
@guarded
def db_upgrade(registry: RegistryOption = None):
    """Create the registry or migrate it to the newest schema.

    Example: fdi-audit db upgrade --registry bench.sqlite
    """
    from fdi_audit.registry.service import db_upgrade as run

    display, before, after = run(registry)
    typer.echo(f"registry {display}: {before or 'empty'} -> {after}")


@db_app.command("current")
@guarded
def db_current(registry: RegistryOption = None):
    """Print the registry's schema revision and the newest one this fdi-audit knows.

    Example: fdi-audit db current --registry bench.sqlite
    """
    from fdi_audit.registry.service import db_current as run

    display, current, head = run(registry)
    state_ = "up to date" if current == head else "needs `fdi-audit db upgrade`"
    typer.echo(f"registry {display}: revision {current or 'none (empty)'}, newest {head} ({state_})")


def main() -> None:
    """The console script: the app, then the end of the process without the interpreter's
    teardown, where pyarrow's C++ thread pools can abort it after the work is done and
    printed ("terminate called without an active exception", SIGABRT: apache/arrow#34314;
    2 of 852 hostile-suite cases). Exit codes are the app's."""
    try:
        app()
        code = 0
    except SystemExit as end:
        code = end.code
    if isinstance(code, str):
        print(code, file=sys.stderr)
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code or 0)


if __name__ == "__main__":
    sys.exit(main())
