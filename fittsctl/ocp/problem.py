"""The stochastic reaching plan as an optimal control problem: a transcription, a formulation and IPOPT.

A :class:`ReachingProblem` is built once per (arm, intervals, formulation, solver settings) and solved
for many tasks, replans and trials: what varies between solves enters as NLP parameters (target,
radius, velocity accuracy, noise, ``P_0``, weights) or through the variable bounds (the start state and,
for a replan, the first activation), so nothing is rebuilt. :func:`problem_for` keeps one per process.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fittsctl.config import InitialGuess, PlanningSettings, SolverSettings, TaskConfig
from fittsctl.errors import ConfigError
from fittsctl.models.arm import ArmModel, model_structure, parameter_values
from fittsctl.ocp.compilation import COMPILE_FIRST, compile_choice, compiler_flags, compiler_missing
from fittsctl.ocp.formulations import FORMULATIONS, OpenLoopFormulation
from fittsctl.ocp.structure import derivative_functions
from fittsctl.ocp.transcription import (
    FirstGuess,
    Formulation,
    PlanParameters,
    PlanSolution,
    TrajectoryGuess,
    TrapezoidalTranscription,
    WarmStart,
)

# IPOPT options of a warm-started replan: start from the given primal-dual point with a small barrier.
WARM_START_OPTIONS = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-4,
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}


class ReachingProblem:
    """The plan NLP of one arm, number of intervals, formulation and IPOPT configuration.

    Build it once (``build_time_s`` says how long that took) and call :meth:`solve` for every task,
    replan or trial. A second IPOPT instance with :data:`WARM_START_OPTIONS` over the same NLP serves
    warm-started solves; it is built on first use and reuses the first one's derivative functions.
    ``expected_solves``: how many solves the run expects of it, which decides whether its derivatives are
    compiled first (:func:`fittsctl.ocp.compilation.compile_choice`; by default they are).
    """

    def __init__(self, model: ArmModel, intervals: int, solver: SolverSettings, formulation: Formulation,
                 expected_solves: float = math.inf):
        started = time.perf_counter()
        self.intervals, self.settings, self.formulation = intervals, solver, formulation
        self.transcription = TrapezoidalTranscription(model, intervals, self.formulation)
        self.n_variables, self.n_constraints = self.transcription.n_variables, self.transcription.n_constraints
        self.evaluation = derivative_functions(self.transcription, solver, expected_solves, formulation.compile_break_even_solves)
        """How the NLP's derivatives are evaluated (compiled or the virtual machine), with their build times."""
        self._solvers = {(): self._ipopt("reaching_plan", self._options(ipopt_options(solver, formulation)))}
        self.warm_build_time_s = 0.0
        self.build_time_s = time.perf_counter() - started

    # --- IPOPT ---------------------------------------------------------------------------------

    def _options(self, options: dict) -> dict:
        """``options`` with the stage templates' derivative functions (compiled, or uncompiled while they
        compile in the background), if any. The oracle then evaluates only the cost, the constraints and the
        cost gradient, where common-subexpression elimination over the flat NLP costs half a second of build
        and saves nothing measurable."""
        if not self.evaluation.functions:
            return options
        return {**options, **self.evaluation.functions, "oracle_options": {"cse": False}}

    def _ipopt(self, name: str, options: dict) -> ca.Function:
        return _ipopt_function(name, self.transcription.nlp, options, self.settings)

    def _solver(self, overlay: dict) -> ca.Function:
        """The IPOPT instance with the options ``overlay`` over the cold solve's, built on first use."""
        key = tuple(sorted(overlay.items()))
        if key not in self._solvers:
            started = time.perf_counter()
            options = self._options(ipopt_options(self.settings, self.formulation))
            options["ipopt"] = {**options["ipopt"], **overlay}
            cold = self._solvers[()]
            # reuse the derivative functions generated for the cold solver instead of generating them again
            options.update(jac_g=cold.get_function("nlp_jac_g"), grad_f=cold.get_function("nlp_grad_f"))
            if self.settings.hessian == "exact":
                options["hess_lag"] = cold.get_function("nlp_hess_l")
            warm = overlay == WARM_START_OPTIONS
            self._solvers[key] = self._ipopt("reaching_replan" if warm else "reaching_plan_variant", options)
            if warm:
                self.warm_build_time_s = time.perf_counter() - started
        return self._solvers[key]

    # --- solving -------------------------------------------------------------------------------

    def initial_guess(self, parameters: PlanParameters, guess: InitialGuess) -> WarmStart:
        """A first guess: the mean movement of ``guess`` (see :meth:`TrapezoidalTranscription.interpolated_guess`),
        the formulation's variables along it, and zero multipliers."""
        return self.cold_start(parameters, self.transcription.interpolated_guess(parameters, guess))

    def cold_start(self, parameters: PlanParameters, trajectory: TrajectoryGuess) -> WarmStart:
        """A first guess along the mean movement ``trajectory``: the formulation's variables guessed along
        it, and zero multipliers."""
        primal = self.transcription.guess(trajectory, parameters)
        return WarmStart(primal, np.zeros(self.n_variables), np.zeros(self.n_constraints))

    def shifted_start(self, previous: PlanSolution, elapsed_s: float, parameters: PlanParameters) -> WarmStart:
        """A replan's start: ``previous`` moved ``elapsed_s`` forward (see
        :meth:`TrapezoidalTranscription.shifted_guess`), with ``previous``'s multipliers."""
        nlp = self.transcription
        primal = nlp.guess(nlp.shifted_guess(previous, elapsed_s, parameters), parameters)
        return WarmStart(primal, previous.warm_start.bound_multipliers, previous.warm_start.constraint_multipliers)

    def solve(self, parameters: PlanParameters, start: WarmStart, warm: bool = False, ipopt: dict | None = None,
              box: Mapping[str, float] | None = None) -> PlanSolution:
        """Solve the plan for ``parameters`` from the primal values in ``start``; with ``warm``, from its
        primal and dual values through IPOPT's warm start (for replans from a previous solution). ``ipopt``:
        options over the task's for this solve (a random start's, :func:`random_start_options`), on the
        same NLP and derivative functions. ``box``: bounds on named variable blocks for this solve
        (:meth:`TrapezoidalTranscription.bounds`)."""
        nlp = self.transcription
        lbx, ubx, lbg, ubg = nlp.bounds(parameters, box)
        solver = self._solver({**(WARM_START_OPTIONS if warm else {}), **(ipopt or {})})
        started = time.perf_counter()
        with _interruptible():
            result = solver(
                x0=np.clip(start.primal, lbx, ubx),
                lam_x0=start.bound_multipliers,
                lam_g0=start.constraint_multipliers,
                p=nlp.parameter_vector(parameters),
                lbx=lbx,
                ubx=ubx,
                lbg=lbg,
                ubg=ubg,
            )
        solve_time_s = time.perf_counter() - started
        stats = solver.stats()
        if stats["return_status"] == "Invalid_Option":
            raise _rejected(self.settings)

        decision = np.array(result["x"]).ravel()
        constraint_multipliers = np.array(result["lam_g"]).ravel()
        values = nlp.unpack(decision)
        duration = float(values["duration"][0, 0])
        return PlanSolution(
            time=np.linspace(0.0, duration, nlp.points),
            state=values["state"],
            activation=values["activation"],
            covariance=self.formulation.covariance(nlp, values, parameters),
            duration=duration,
            objective=float(result["f"]),
            success=bool(stats["success"]),
            return_status=str(stats["return_status"]),
            iterations=int(stats.get("iter_count", 0)),
            solve_time_s=solve_time_s,
            evaluation_time_s=sum(seconds for name, seconds in stats.items() if name.startswith("t_wall_nlp_")),
            warm_start=WarmStart(decision, np.array(result["lam_x"]).ravel(), constraint_multipliers),
            formulation_values={name: values[name] for name in nlp.formulation_blocks},
            terminal_multipliers=nlp.terminal_multipliers(constraint_multipliers),
            feedback=self.formulation.feedback_law(nlp, values, parameters),
        )


def ipopt_options(settings: SolverSettings, formulation: Formulation | None = None) -> dict:
    """The nlpsol options of a cold solve with ``settings``, after the ``formulation``'s own IPOPT defaults."""
    ipopt = {
        "max_iter": settings.max_iter,
        "tol": settings.tol,
        "dual_inf_tol": settings.dual_inf_tol,
        "constr_viol_tol": settings.constr_viol_tol,
        "print_level": settings.print_level,
        "linear_solver": settings.linear_solver,
        "hessian_approximation": settings.hessian,
        "sb": "yes",
    }
    if formulation is not None:
        ipopt.update(formulation.ipopt_defaults)
    if settings.constr_mult_init_max is not None:
        ipopt["constr_mult_init_max"] = settings.constr_mult_init_max
    ipopt.update(settings.ipopt)
    return {"ipopt": ipopt, "print_time": False, "error_on_fail": False, "oracle_options": {"cse": True}}


def _ipopt_function(name: str, nlp: dict, options: dict, settings: SolverSettings) -> ca.Function:
    try:
        return ca.nlpsol(name, "ipopt", nlp, options)
    except RuntimeError as error:
        reason = str(error).strip().splitlines()[-1].split(": ", 1)[-1]
        raise ConfigError("solver", f"{settings.ipopt}: {reason}", key="ipopt") from None


def _rejected(settings: SolverSettings) -> ConfigError:
    return ConfigError(
        "solver",
        f"IPOPT rejected the options (linear_solver {settings.linear_solver!r}, ipopt {settings.ipopt}); "
        "the HSL linear solvers need their library installed, MUMPS is bundled",
        key="linear_solver",
    )


@contextmanager
def _interruptible() -> Iterator[None]:
    """Ctrl-C during a solve is a KeyboardInterrupt after it, not a failed solve: CasADi catches the
    interrupt inside IPOPT (status NonIpopt_Exception_Thrown). Only where Python's own Ctrl-C handler is
    in place (the main thread of a process that has not ignored it)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    interrupted = []

    def note(signum, frame):
        interrupted.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, note)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if interrupted:
        raise KeyboardInterrupt


RANDOM_GUESS = "random first guess"
"""The ``first_guess`` of a plan solved from a random start of multi-start planning (fittsctl/ocp/multi_start.py)."""
OPEN_LOOP_GUESS_WIDENINGS = 5
"""Where the open-loop plan of a task is infeasible, its radius is doubled up to this many times to find an
open-loop optimum to start the plan from (the smallest feasible radius of r 2^k)."""


def solve_first_plan(task: TaskConfig, problem: ReachingProblem, parameters: PlanParameters,
                     guess: TrajectoryGuess | None = None) -> PlanSolution:
    """Solve ``problem`` for ``parameters`` (of ``task``) from its first guess, recorded in the solution.

    An open-loop plan starts from ``guess`` (a random start of multi-start planning), by default the
    task's ``initial_guess``. Any other formulation starts from the open-loop optimum of the same task
    from that guess (solved first, on the open-loop NLP of the same arm, N and solver settings), its own
    variables guessed along it (the feedback plan: K = 0), so it converges wherever the open-loop plan does.
    Where the open-loop plan is infeasible (a small target), the radius is doubled until it is feasible (at
    most :data:`OPEN_LOOP_GUESS_WIDENINGS` times); the formulation's plan at that radius, from the open-loop
    optimum there, then warm-starts the plan at the task's radius (9-27 iterations instead of 90-230 from
    the open-loop optimum, measured on the example reach at radii 0.002-0.01 m). If no radius tried is
    feasible open loop, the plan starts from the guess itself. Each solve from the formulation's own first
    guess (K = 0) is made within its first-solve box (:func:`_solve_within_box`).
    """
    source = RANDOM_GUESS if guess is not None else "initial_guess"
    options = random_start_options(task.planning) if guess is not None else None
    if guess is None:
        guess = problem.transcription.interpolated_guess(parameters, task.initial_guess)
    if isinstance(problem.formulation, OpenLoopFormulation):
        solution = problem.solve(parameters, problem.cold_start(parameters, guess), ipopt=options)
        return dataclasses.replace(solution, first_guess=FirstGuess(source))
    open_loop = problem_for(task.with_changes(formulation=OpenLoopFormulation.name), task.planning.starts)
    widening, wider, optimum, spent = _feasible_open_loop(open_loop, parameters, guess, options)
    if widening is None:
        solution, source = _solve_within_box(problem, parameters, problem.cold_start(parameters, guess), spent, source, options)
        return dataclasses.replace(solution, first_guess=FirstGuess(source, float("nan"), *_spent(spent)))

    start = problem.cold_start(wider, TrajectoryGuess(optimum.state, optimum.activation, optimum.duration))
    if widening == 0:
        solution, source = _solve_within_box(problem, parameters, start, spent, "open-loop optimum")
        return dataclasses.replace(solution, first_guess=FirstGuess(source, wider.radius, *_spent(spent)))
    at_wider, _ = _solve_within_box(problem, wider, start, spent, "open-loop optimum")
    spent.append(at_wider)
    if at_wider.success:
        record = FirstGuess(f"{problem.formulation.name} plan at a larger radius", wider.radius, *_spent(spent))
        return dataclasses.replace(problem.solve(parameters, at_wider.warm_start, warm=True), first_guess=record)
    solution, source = _solve_within_box(problem, parameters, start, spent, "open-loop optimum at a larger radius")
    return dataclasses.replace(solution, first_guess=FirstGuess(source, wider.radius, *_spent(spent)))


def _solve_within_box(problem: ReachingProblem, parameters: PlanParameters, start: WarmStart, spent: list[PlanSolution],
                      source: str, ipopt: dict | None = None) -> tuple[PlanSolution, str]:
    """The formulation's plan from ``start`` (its own variables at their guess: K = 0 for the feedback plan),
    solved first within the formulation's :attr:`~fittsctl.ocp.transcription.Formulation.first_solve_box`.
    Where that optimum reaches the box, the plan is solved again without it, warm from there (from
    ``start`` if the boxed solve failed), and the boxed solve goes to ``spent``. Returns the solution and
    the first guess's ``source``: ``source``, or the boxed plan where the second solve started from it."""
    box = problem.formulation.first_solve_box
    if not box:
        return problem.solve(parameters, start, ipopt=ipopt), source
    boxed = problem.solve(parameters, start, ipopt=ipopt, box=box)
    if boxed.success and not problem.transcription.reaches_box(boxed.warm_start.primal, box):
        return boxed, source
    spent.append(boxed)
    if boxed.success:
        bounded = ", ".join(box)
        return problem.solve(parameters, boxed.warm_start, warm=True), f"{problem.formulation.name} plan with bounded {bounded}"
    return problem.solve(parameters, start, ipopt=ipopt), source


def _feasible_open_loop(open_loop: ReachingProblem, parameters: PlanParameters, guess: TrajectoryGuess,
                        options: dict | None, first: int = 0) -> tuple[int | None, PlanParameters, PlanSolution, list[PlanSolution]]:
    """The open-loop plan from ``guess`` at the radius r 2^k, k = ``first``, ``first`` + 1, ... up to
    :data:`OPEN_LOOP_GUESS_WIDENINGS`, until one converges: ``(k, parameters at that radius, its optimum,
    every solve)``, k None if none did (then the last two are the last radius tried and its solve)."""
    spent = []
    for widening in range(first, OPEN_LOOP_GUESS_WIDENINGS + 1):
        wider = dataclasses.replace(parameters, radius=parameters.radius * 2**widening)
        optimum = open_loop.solve(wider, open_loop.cold_start(wider, guess), ipopt=options)
        spent.append(optimum)
        if optimum.success:
            return widening, wider, optimum, spent
    return None, wider, optimum, spent


@dataclass(frozen=True)
class RadiusHint:
    """Why an open-loop plan may have failed: its radius against the smallest radius r 2^k at which the same
    open-loop plan converges (found as a feedback plan finds its first guess, :func:`_feasible_open_loop`)."""

    radius_m: float
    """The task's radius r, m."""
    status: str
    """IPOPT's status at r."""
    failed_radii_m: tuple[float, ...]
    """The larger radii tried at which it failed too, m."""
    feasible_radius_m: float
    """The smallest radius tried at which it converged, m."""

    @property
    def text(self) -> str:
        """The hint as ``fittsctl plan`` prints it (after ``hint: ``)."""
        failed = "".join(f" and at r = {radius:.3f} m" for radius in self.failed_radii_m)
        at = f"at r = {self.radius_m:.3f} m{failed}"
        verdict = (f"is infeasible {at}, and feasible" if self.status == INFEASIBLE
                   else f"does not converge ({self.status}) {at}, and converges")
        return (f"the open-loop plan {verdict} at r = {self.feasible_radius_m:.3f} m on this reach: motor noise sets a "
                "floor on the end-point spread of an open-loop movement; a feedback plan reaches smaller targets: "
                "--set formulation=feedback")


INFEASIBLE = "Infeasible_Problem_Detected"


def open_loop_radius_hint(task: TaskConfig, problem: ReachingProblem, failed: PlanSolution) -> RadiusHint | None:
    """For an open-loop plan of ``task`` that failed (``failed``, from the task's first guess), the radius at
    which it converges (:class:`RadiusHint`), if a larger one tried does: the end-point accuracy bound is then
    the likely cause. None for any other formulation, a converged plan, or where no larger radius helps. Costs
    up to :data:`OPEN_LOOP_GUESS_WIDENINGS` open-loop solves (about a second on the reach at N = 40)."""
    if failed.success or not isinstance(problem.formulation, OpenLoopFormulation):
        return None
    parameters = plan_parameters(task)
    guess = problem.transcription.interpolated_guess(parameters, task.initial_guess)
    widening, wider, _, _ = _feasible_open_loop(problem, parameters, guess, None, first=1)
    if widening is None:
        return None
    failed_radii = tuple(parameters.radius * 2**k for k in range(1, widening))
    return RadiusHint(parameters.radius, failed.return_status, failed_radii, wider.radius)


def random_start_options(planning: PlanningSettings) -> dict:
    """IPOPT options of a solve from a random first guess: its own iteration limit and barrier strategy."""
    return {"max_iter": planning.max_iter, "mu_strategy": planning.mu_strategy}


def _spent(solutions: list[PlanSolution]) -> tuple[int, float]:
    """Total IPOPT iterations and solve time of ``solutions``."""
    return sum(s.iterations for s in solutions), sum(s.solve_time_s for s in solutions)


_checked_settings: set[str] = set()


def check_solver_settings(settings: SolverSettings) -> None:
    """Raise :class:`ConfigError` if IPOPT refuses ``settings`` (an unknown option, a missing linear solver),
    found by building and solving a one-variable NLP with them: milliseconds, before any folder is touched;
    if ``$FITTSCTL_CFLAGS`` is not allowed (unless ``solver.compile: never``); or if ``solver.compile: always``
    finds no C compiler."""
    if settings.compile != "never":
        compiler_flags()  # a bad $FITTSCTL_CFLAGS is bad input before any folder is made, whatever was checked before
    key = settings.model_dump_json()
    if key in _checked_settings:
        return
    if settings.compile == "always":
        compiler_missing(settings.compile)
    x = ca.SX.sym("x")
    options = ipopt_options(settings)
    options["ipopt"] = {**options["ipopt"], "print_level": 0}
    solver = _ipopt_function("check_options", {"x": x, "f": (x - 1) ** 2}, options, settings)
    solver(x0=0.0)
    if solver.stats()["return_status"] == "Invalid_Option":
        raise _rejected(settings)
    _checked_settings.add(key)


_problems: dict[str, ReachingProblem] = {}


def _problem_key(task: TaskConfig) -> str:
    # the model's structure, never its values: they are the NLP's parameters
    return "|".join((model_structure(task.model), str(task.intervals), FORMULATIONS[task.formulation].task_key(task),
                     task.solver.model_dump_json()))


def problem_for(task: TaskConfig, expected_solves: float = math.inf) -> ReachingProblem:
    """The problem for this task's arm, intervals, formulation and solver settings, built once per process.

    ``expected_solves``: how many solves of it this run expects (:func:`expected_solves`), together with what
    :func:`expect_solves` registered for it in this process; it decides whether the derivatives are compiled
    first (:func:`fittsctl.ocp.compilation.compile_choice`; by default they are). A problem built for a one-off
    run on the virtual machine is built again, once, if a later call expects enough solves to compile first,
    or once its background compile has published the library (a notebook solving task after task then
    switches to the compiled library within a minute or so)."""
    formulation_type = FORMULATIONS[task.formulation]
    key = _problem_key(task)
    expected = max(expected_solves, _expected.get(key, 0.0))
    built = _problems.get(key)
    if built is not None and built.evaluation.background and (built.evaluation.background_library_ready() or compile_choice(
            task.solver.compile, expected, formulation_type.compile_break_even_solves) == COMPILE_FIRST):
        built = None
    if built is None:
        check_solver_settings(task.solver)
        model = ArmModel.build(task.model)
        built = _problems[key] = ReachingProblem(model, task.intervals, task.solver, formulation_type.for_task(model, task), expected)
    return built


def expected_solves(task: TaskConfig, mode: str = "plan") -> int:
    """How many solves of the task's own NLP a run of ``mode`` expects: a plan one per random start (two for a
    feedback plan: at a larger radius, then warm-started at the task's); an MPC reach (``mpc``) one per repeat
    and replan, ``ceil(initial_guess.duration_s / mpc.replan_interval)`` replans per repeat (at most
    ``mpc.max_replans``). A feedback plan's open-loop first guess adds ``planning.starts`` solves of the
    open-loop NLP (see :func:`expect_solves`)."""
    if mode == "mpc":
        replans = min(task.mpc.max_replans, math.ceil(task.initial_guess.duration_s / task.mpc.replan_interval))
        return task.mpc.repeats * (1 + replans)
    return task.planning.starts * (1 if task.formulation == OpenLoopFormulation.name else 2)


_expected: dict[str, float] = {}
"""Solves this process expects of each NLP (by problem key), registered by :func:`expect_solves`."""


def expect_solves(runs: Iterable[tuple[TaskConfig, str]]) -> dict[str, tuple[TaskConfig, float]]:
    """Register with this process the solves that ``runs`` (task, mode) expect of each NLP they need (a
    feedback plan's open-loop first guess included), so that :func:`problem_for` decides on compiling for all
    of them rather than for the first run alone. Returns each NLP's task and this call's total."""
    needed: dict[str, tuple[TaskConfig, float]] = {}

    def add(task: TaskConfig, solves: float) -> None:
        key = _problem_key(task)
        needed[key] = (task, needed.get(key, (task, 0.0))[1] + solves)

    for task, mode in runs:
        add(task, expected_solves(task, mode))
        if task.formulation != OpenLoopFormulation.name:
            add(task.with_changes(formulation=OpenLoopFormulation.name), task.planning.starts)
    for key, (_, solves) in needed.items():
        _expected[key] = _expected.get(key, 0.0) + solves
    return needed


def compile_ahead(runs: Iterable[tuple[TaskConfig, str]]) -> None:
    """Compile into the cache, once each, the NLPs that ``runs`` (task, mode) need (a feedback plan's
    open-loop guess included), so that worker processes started next load them rather than each compiling
    the same code: each compiled first if the runs' solves of it together repay that
    (:func:`fittsctl.ocp.compilation.compile_choice`), else in the background (the workers then solve on the
    virtual machine). Nothing for ``solver.compile: never``; without a compiler, ``auto`` says so once here."""
    for task, solves in expect_solves(runs).values():
        if task.solver.compile == "never":
            continue
        model = ArmModel.build(task.model)
        formulation = FORMULATIONS[task.formulation].for_task(model, task)
        derivative_functions(TrapezoidalTranscription(model, task.intervals, formulation), task.solver,
                             solves, formulation.compile_break_even_solves)


def plan_parameters(task: TaskConfig) -> PlanParameters:
    """The first plan's parameters: start at rest in the task's start posture (a model's internal states, such
    as activations, start at the first guess's command: the plan finds the ones that hold the posture)."""
    layout = task.model.layout
    internal = [task.initial_guess.activation] * (layout.n_states - layout.n_mechanical)
    return PlanParameters(
        start_state=np.array([*task.start_joints_rad, *[0.0] * layout.n_joints, *internal]),
        target=np.array(task.target),
        radius=task.radius,
        velocity_accuracy=task.velocity_accuracy,
        motor_noise_std=task.motor_noise_std,
        initial_covariance=np.diag(task.initial_covariance),
        k_u=task.k_u,
        k_t=task.k_t,
        model_parameters=parameter_values(task.model),
        model_config=task.model,
        sensory_noise_std=(task.sensing.position_std, task.sensing.velocity_std),
        excitation_margin=task.feedback.excitation_margin,
    )
