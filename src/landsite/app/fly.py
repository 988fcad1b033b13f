"""The main job as one library call: :func:`fly_mission` builds the world, the sensor and the flight
computer of a strategy, flies it, asks the evaluator for the verdict and writes the outputs.

``landsite fly``, ``landsite evaluate`` (each of its Monte Carlo missions), the tests and
``benchmarks/bench_fly.py`` all call it; nothing else assembles a mission on the embedded city::

    >>> from landsite.config import load_config
    >>> cfg = load_config(overrides={"city": {"size_m": 200.0}})
    >>> record = fly_mission(cfg, 3, sensor="oracle")               # doctest: +SKIP
    >>> record["outcome"], record["site_safe"], record["site_truly_safe"]  # doctest: +SKIP
    ('landed', True, True)

A mission is a pure function of (strategy, seed, configuration): the city, the navigation error, the
sensor noise and the oracle's noise all come from the seed, so the same call gives the same record
(timings aside) on any machine and in any process.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from landsite.app.parts import check_sensor_available, check_simulator_choice, default_sensor
from landsite.errors import InputError
from landsite.mission.events import Building, MissionEvent, Progress, Ready, Started, ignore
from landsite.validate import MAX_SEED, whole_number


def fan_out(*listeners):
    """One progress callback that calls each of ``listeners`` (None ones skipped) in turn."""
    active = [f for f in listeners if f is not None]

    def progress(event: MissionEvent) -> None:
        for f in active:
            f(event)

    return progress


def fly_mission(cfg, seed: int, *, sensor: str | None = None, belief: str | None = None,
                strategy: str = "ours", out: str | Path | None = None,
                progress: Progress | None = None, resume: bool = False,
                overwrite: bool = False, simulator: str = "embedded",
                recording: str | Path | None = None, mavlink: str | None = None,
                mcap: str | Path | None = None) -> dict:
    """Fly one mission of ``strategy`` in ``simulator`` (the embedded city of ``seed`` by default);
    return the judged record.

    Parameters
    ----------
    cfg : Config
        The configuration (the strategy adapts its own copy, e.g. the binomial belief).
    seed : int
        City and mission seed.
    sensor : {"bisenet", "oracle"}, optional
        The segmenter (default :func:`default_sensor`); strategies that fly without a network
        (``geometric``, ``omniscient``) ignore it.
    belief : {"gbd", "binomial"}, optional
        Overrides ``mission.belief`` for the descent strategies.
    strategy : str
        A name of :data:`landsite.app.strategies.STRATEGIES`.
    out : path, optional
        Output directory, written by this process alone (:func:`landsite.files.output_dir`: a
        second writer is refused, naming this one): ``mission.json`` (and for the descent strategies
        ``report.html`` and ``descent.gif``), replaced as one set when the mission has ended
        (:func:`landsite.files.staged_set`), and the resumable state in ``out/state``. Checked
        before flying.
    progress : callable(event), optional
        Gets :mod:`landsite.mission.events`' events: Started with what will fly, Building before the
        world is built, then the flight computer's own (BatchPlanned, FrameDone, Decision, ...,
        Ended).
    resume : bool
        Continue the mission saved in ``out/state`` (descent strategies; same seed, sensor and
        configuration): the saved commands are flown again from ``reset(seed)``, which needs a
        deterministic simulator (AirSim: a steppable clock, no wind or noise).
    overwrite : bool
        Start afresh even where ``out/state`` holds an unfinished mission, or write into an ``out``
        another command wrote (without it, both are refused: the saved mission, or the other
        command's outputs, would be lost).
    simulator : {"embedded", "airsim"}
        Where to fly: the embedded city of ``seed``, or the AirSim of the ``airsim`` section
        (:class:`landsite.sim.airsim.AirSimSimulator`; its verdicts are None unless it has truth).
    recording : path, optional
        Write a recording of the flight into this new directory (:class:`landsite.sim.recording.Recorder`;
        ``landsite replay`` rebuilds its belief maps). Descent strategies only.
    mavlink : str, optional
        Fly through the autopilot at this pymavlink connection (``mavlink.connection``):
        :class:`landsite.sim.autopilot.AutopilotSimulator`, ``simulator`` playing its camera and
        truth; the mission's declaration starts the landing target.
    mcap : path, optional
        Write the mission as MCAP with Foxglove's schemas into this file when it ends
        (:class:`landsite.report.mcap_log.McapLog`). Descent strategies only.

    Returns
    -------
    dict
        The mission record with the evaluator's verdicts (:func:`landsite.app.verdict.judge`)
        and ``wall_s``, the seconds it took to build, fly and judge; with ``out`` also
        ``outputs``, the files written (name -> path; not in ``mission.json`` itself).
    """
    from landsite.app.strategies import get_strategy
    from landsite.config import Config, replace
    from landsite.files import output_dir

    t0 = time.perf_counter()
    if not isinstance(cfg, Config):
        raise InputError(f"cfg must be a landsite Config, got {type(cfg).__name__}")
    whole_number("seed", seed, 0, MAX_SEED)
    if resume and overwrite:
        raise InputError("--resume continues the saved mission and --overwrite replaces it: give one")
    strat = get_strategy(strategy)
    cfg = strat.configure(cfg, belief)
    if strat.uses_network:
        sensor = sensor or default_sensor(cfg)
        check_sensor_available(sensor, cfg)
    else:
        sensor = strat.sensor
    check_simulator_choice(simulator, cfg, sensor)
    if recording is not None and not strat.resumable:
        raise InputError(f"--record writes what a descent's sensing pipeline saw; strategy {strategy!r} "
                         "has none")
    if recording is not None and resume:
        raise InputError("--record starts a recording with the flight: it cannot continue a resumed one")
    if mcap is not None:
        check_mcap_path(mcap, strat, resume)
    if mavlink is not None:
        cfg = replace(cfg, mavlink={"connection": mavlink})
    run = _Run(strat, cfg, seed, sensor, simulator, recording, mcap, progress, t0)
    if out is None:
        if resume:
            raise InputError("--resume needs the output directory of the saved mission")
        return run.fly(None, None, False)
    if recording is not None:
        a, b = Path(out).resolve(), Path(recording).resolve()
        if a == b or a.is_relative_to(b) or b.is_relative_to(a):
            raise InputError(f"--record {str(recording)!r} and --out {str(out)!r} must be two folders, "
                             "neither inside the other")
    with output_dir(out, command="fly", owns=(*strat.outputs, "state"), overwrite=overwrite) as out:
        state_dir = _prepare_out(out, strat, resume, overwrite)
        return run.fly(out, state_dir, resume)


def check_mcap_path(path, strat=None, resume: bool = False) -> None:
    """Raise :class:`InputError` before flying when ``--mcap`` cannot be written: a folder there, a
    strategy with no sensing pipeline, a resumed mission (whose start is not flown again)."""
    if Path(path).is_dir():
        raise InputError(f"--mcap {str(path)!r} is a directory, not a file to write")
    if strat is not None and not strat.resumable:
        raise InputError(f"--mcap writes what a descent saw and decided; strategy {strat.name!r} has none")
    if resume:
        raise InputError("--mcap writes a whole mission: it cannot continue a resumed one")


def _prepare_out(out: Path, strat, resume: bool, overwrite: bool) -> Path | None:
    """Check ``out`` for a mission of ``strat`` before it flies; return its state directory.

    The output names must be free of directories; a resume needs a saved mission; a fresh mission
    replaces a finished one, but an unfinished one only with ``overwrite``.
    """
    from landsite.files import check_set_names
    from landsite.mission.checkpoint import saved_mission

    check_set_names(out, strat.outputs)
    state_dir = out / "state" if strat.resumable else None
    if state_dir is not None and state_dir.exists() and not state_dir.is_dir():
        raise InputError(f"{str(state_dir)!r} is a file, not the mission's state directory: remove it "
                         "or choose another --out")
    saved = None if state_dir is None else saved_mission(state_dir)
    if resume:
        if state_dir is None:
            raise InputError(f"--resume needs a resumable strategy; {strat.name!r} flies from scratch")
        if saved is None:
            raise InputError(f"--resume: no saved mission in {str(state_dir)!r}")
    elif saved is not None and not saved["finished"] and not overwrite:
        what = (f"seed {saved['seed']}, sensor {saved['sensor']}, {saved['frames']} frames flown"
                if saved["seed"] is not None else "its state.json is unreadable")
        raise InputError(f"--out {str(out)!r} holds an unfinished mission ({what}): continue it with "
                         "--resume, or replace it with --overwrite")
    elif state_dir is not None and state_dir.exists():
        shutil.rmtree(state_dir)
    return state_dir


class _AutopilotRelay:
    """Hands the mission's progress to a simulator flown through an autopilot (its declaration starts
    the landing target), and closes that link when the mission is over."""

    def __init__(self) -> None:
        self.sim = None

    def __call__(self, event: MissionEvent) -> None:
        if isinstance(event, Ready):  # make_simulator flies through the autopilot: an AutopilotSimulator
            self.sim = event.sim
        elif self.sim is not None:
            self.sim.listen(event)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()


class _Run:
    """One mission of a strategy, flown, judged and (with an output directory) written."""

    def __init__(self, strat, cfg, seed: int, sensor: str, simulator: str, recording, mcap, progress,
                 t0: float) -> None:
        self.strat, self.cfg, self.seed, self.sensor, self.simulator = strat, cfg, seed, sensor, simulator
        self.recording, self.mcap, self.progress, self.t0 = recording, mcap, progress, t0

    def fly(self, out: Path | None, state_dir: Path | None, resume: bool) -> dict:
        from landsite.app.verdict import judge
        from landsite.files import staged_set

        strat, cfg = self.strat, self.cfg
        report = self.progress or ignore
        report(Started(self.seed, strat.name, self.sensor, strat.uses_network, strat.describe(cfg)))
        recorder = None
        if self.recording is not None:
            from landsite.sim.recording import Recorder

            recorder = Recorder(self.recording, cfg, seed=self.seed, sensor=self.sensor)
        autopilot = _AutopilotRelay() if cfg.mavlink.connection is not None else None
        log = None
        if self.mcap is not None:
            from landsite.report.mcap_log import McapLog

            log = McapLog(self.mcap, cfg.mission.kappa)
        report(Building())
        try:
            flight = strat.fly(cfg, self.seed, sensor=self.sensor, simulator=self.simulator,
                               state_dir=state_dir, progress=fan_out(self.progress, recorder, autopilot, log),
                               resume=resume)
        finally:
            for listener in (recorder, autopilot, log):
                if listener is not None:
                    listener.close()
        record = {**judge(flight.sim, flight.record), "strategy": strat.name, "simulator": self.simulator,
                  "wall_s": round(time.perf_counter() - self.t0, 4)}
        if out is not None:
            with staged_set(out, strat.outputs) as stage:
                written = flight.write(stage, record)
            record["outputs"] = {name: str(out / path.name) for name, path in written.items()}
        if recorder is not None:
            record.setdefault("outputs", {})["recording"] = str(recorder.path)
        if log is not None:
            record.setdefault("outputs", {})["mcap"] = str(log.path)
        return record
