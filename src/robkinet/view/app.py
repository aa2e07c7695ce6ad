"""The interactive view: a target gizmo, the sampler's answer, its alternatives and the GUI.

:class:`SamplerView` does everything a browser would trigger through Python calls
(:meth:`~SamplerView.update`, :meth:`~SamplerView.update_from_gizmo`,
:meth:`~SamplerView.random_target`), so tests drive it without one; :func:`serve` runs it
until Ctrl-C.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import random
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import viser

from ..errors import InvalidInputError, RobkinetError
from ..kinematics import DHChain, MobileBaseArm, PlanarChain, make_transform, rot_x, rot_z
from ..kinematics.urdf import UrdfChain
from ..scenarios.ammr import AmmrScenario
from .drawing import (
    DHArmDrawing,
    PlanarDrawing,
    RobotDrawing,
    UrdfDrawing,
    draw_scene,
    draw_workstation,
    load_urdf_model,
    wxyz_of,
)

__all__ = ["Answer", "Alternative", "SamplerView", "serve", "urdf_sampler", "with_scene",
           "MAX_STOCHASTIC"]

#: alternatives offered for a stochastic sampler (RS: independent draws)
MAX_STOCHASTIC = 8
#: bolt markers drawn on the battery pack (a fixed draw of the scenario's bolts)
N_BOLT_MARKERS = 16
OK_RGB, FAIL_RGB, GHOST_RGB = (60, 190, 90), (225, 70, 60), (110, 160, 255)
GHOST_OPACITY = 0.3


@dataclass(frozen=True)
class Alternative:
    """One answer with its exact check (errors in metres and radians)."""

    config: np.ndarray        #: the sampler's output ``(out_dim,)``
    full_config: np.ndarray   #: the robot's whole configuration ``(dof,)``
    ok: bool
    position_error: float
    rotation_error: float
    reason: str               #: ``"ok"`` or what failed (``CheckResult.reasons()``)
    #: the colliding pair (``"LINK / obstacle i (box)"``) when the check found a collision
    collision_pair: str | None = None

    def summary(self) -> str:
        """``"ok|failed <mm> mm <deg>°"``, plus ``" collides <pair>"`` for a collision."""
        return (f"{'ok' if self.ok else 'failed'} {1e3 * self.position_error:.2f} mm "
                f"{math.degrees(self.rotation_error):.2f}°"
                + (f" collides {self.collision_pair}" if self.collision_pair else ""))


@dataclass(frozen=True)
class Answer(Alternative):
    """The answer to one target, its alternatives (best first) and the time they took."""

    target: torch.Tensor = None                                   #: ``(1, 4, 4)`` float64
    alternatives: tuple[Alternative, ...] = field(default_factory=tuple)
    latency_s: float = 0.0   #: ``sample`` plus ``sample_many`` (the sampler's answering time)
    refine: bool = False


def urdf_sampler(urdf: str, end_link: str, device: str = "cpu", scene: str | Path | None = None):
    """What ``robkinet view --urdf FILE --end-link L [--scene S]`` shows for a robot without a
    trained sampler: random sampling (RS) on its reaching scenario (with refinement, its answers
    are Levenberg–Marquardt solutions from random starts). ``scene``, a
    :class:`~robkinet.collision.Scene` JSON file, adds collisions with its obstacles and
    self-collisions to the exact check (the URDF spec's ``#scene=FILE``)."""
    from ..config import TrainConfig
    from ..methods import make_sampler
    from ..scenarios import scenario, urdf_spec

    spec = urdf_spec(urdf, end_link, scene=scene)
    return make_sampler("rs").setup(scenario(spec), TrainConfig(scenario=spec, method="rs",
                                                                device=device))


def with_scene(sampler, scene: str | Path):
    """``sampler`` (set up, e.g. ``rk.pretrained("panda")``) answering in its URDF robot's
    reaching scenario with the obstacles of ``scene`` (a :class:`~robkinet.collision.Scene`
    JSON file), as ``robkinet view --scene`` shows it: the same robot and the same network
    (weights copied), its scenario rebuilt from the URDF spec with ``#scene=FILE``, so the exact
    check (``ok``) counts collisions with those obstacles and self-collisions, and targets are
    collision-free. A scene the sampler already had (``panda-shelf``'s shelf) is replaced, not
    added to.

    Raises :class:`~robkinet.errors.InvalidInputError` for a robot that is not a URDF chain
    (planar2, the AMMR), and the scene loader's error for a missing or invalid file."""
    from ..methods import make_sampler
    from ..scenarios import scenario, urdf_spec

    scn = sampler.scenario
    robot = scn.robot
    arm = robot.arm if isinstance(robot, MobileBaseArm) else robot
    if not isinstance(arm, UrdfChain):
        kind = type(robot).__name__ + (f" of a {type(arm).__name__}" if arm is not robot else "")
        named = f"{robot.name}, " if robot.name != scn.name else ""
        raise InvalidInputError(f"--scene needs a URDF robot; {scn.name} is {named}a {kind}, "
                                "not a URDF chain")
    spec = urdf_spec(arm.path, arm.end_link, arm.base_link, mobile=arm is not robot, scene=scene)
    config = sampler.config.replace(scenario=spec)
    rebuilt = make_sampler(config.method).setup(scenario(spec), config)
    rebuilt.load_state_dict(sampler.model_state())
    return rebuilt


class SamplerView:
    """A viser page for one sampler: drag the gizmo and the robot follows.

    On every target (:meth:`update`) the sampler answers ``sample(T, refine=...)``, the robot
    moves to the answer's whole configuration (``scenario.full_configuration``, e.g. ammr-dc's
    base plus the arm's closed-form IK), and ``sample_many(T, k)`` gives ``k`` alternatives
    drawn as translucent ghosts, each labelled ok/failed with its errors. Targets are
    projected as the scenario needs: planar2's onto the plane z = 0, the AMMR's to the tool
    pointing down (only the gizmo's yaw counts), a URDF robot's is the full pose.

    ``last_answer`` is the last :class:`Answer`, ``last_config`` its whole configuration
    ``(robot.dof,)``; ``robot`` is the drawing (its ``joint_state`` is what the page shows),
    ``ghosts`` the alternatives' drawings. ``port=0`` takes a free port (see :attr:`port`).
    """

    def __init__(self, sampler, host: str = "127.0.0.1", port: int = 8080, *, refine: bool = True,
                 alternatives: int | None = None, seed: int | None = None,
                 server: viser.ViserServer | None = None):
        if getattr(sampler, "scenario", None) is None:
            raise InvalidInputError("sampler: expected a set-up sampler (rk.pretrained(...), "
                                    "load_run(...))")
        self.sampler = sampler
        self.scenario = scn = sampler.scenario
        self.refine = bool(refine)
        self.max_alternatives = (int(sampler.heads) if sampler.heads > 1
                                 else MAX_STOCHASTIC if sampler.stochastic else 0)
        default = self.max_alternatives if sampler.heads > 1 else 0
        self.alternatives = default if alternatives is None else int(alternatives)
        if not 0 <= self.alternatives <= self.max_alternatives:
            raise InvalidInputError(f"alternatives: expected 0..{self.max_alternatives} for this "
                                    f"sampler, got {alternatives}")
        robot = scn.robot
        self.arm = robot.arm if isinstance(robot, MobileBaseArm) else robot
        if isinstance(scn, AmmrScenario):
            self.projection = "tool-down"
        elif isinstance(self.arm, PlanarChain) and not isinstance(robot, MobileBaseArm):
            self.projection = "plane"
        else:
            self.projection = "pose"
        self._rng = random.Random(seed)
        self._lock = threading.RLock()          # one update at a time moves the scene
        self._pending_lock = threading.Lock()
        self._busy = threading.Lock()
        self._pending: tuple[torch.Tensor, bool] | None = None
        self._stopped = threading.Event()
        self.last_answer: Answer | None = None
        self._own_server = server is None
        if server is None:
            with contextlib.redirect_stdout(io.StringIO()):  # viser's URL box: serve() prints one
                server = viser.ViserServer(host=host, port=port, label="robkinet view",
                                           verbose=False)
        self.server = server
        self.requested_port = port
        try:
            self._build()
            self.update(scn.sample_targets(1, seed=0, dtype=torch.float64))
        except BaseException:
            self.stop()
            raise

    # -- the page --------------------------------------------------------------------------
    @property
    def host(self) -> str:
        return self.server.get_host()

    @property
    def port(self) -> int:
        """The port the page is served on (viser moves to the next free one if it is taken)."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def last_config(self) -> np.ndarray | None:
        """The whole configuration ``(robot.dof,)`` of the last answer (what the robot shows)."""
        return None if self.last_answer is None else self.last_answer.full_config

    def _build(self) -> None:
        scn, s = self.scenario, self.server
        s.scene.set_up_direction("+z")
        size = self._scene_size()
        s.scene.add_grid("/grid", width=4 * size, height=4 * size, cell_size=size / 10,
                         section_size=size / 2, plane="xy")
        self._model = None
        if isinstance(self.arm, UrdfChain):
            self._model = load_urdf_model(Path(self.arm.path))
        if isinstance(scn, AmmrScenario):
            g = torch.Generator().manual_seed(0)
            draw_workstation(s, scn.ws, scn.ws.sample_bolts(N_BOLT_MARKERS, g).numpy())
        #: the obstacles drawn (a scenario with a collision model's scene)
        self.obstacles = draw_scene(s, scn.collision.scene) if scn.collision is not None else []
        self.robot = self._drawing("/robot", None)
        self.ghosts: list[RobotDrawing] = [self._drawing(f"/ghosts/{i}", i)
                                           for i in range(self.max_alternatives)]
        r = 0.012 * size
        self.ghost_tools = [s.scene.add_icosphere(f"/ghost_tools/{i}", radius=r, color=GHOST_RGB)
                            for i in range(self.max_alternatives)]
        self._label_step = 0.04 * size
        self.ghost_labels = [s.scene.add_label(f"/ghost_labels/{i}", "") for i in
                             range(self.max_alternatives)]
        for g_ in (*self.ghosts, *self.ghost_tools, *self.ghost_labels):
            g_.visible = False
        self.target_frame = s.scene.add_frame("/target", axes_length=0.08 * size,
                                              axes_radius=0.004 * size)
        self.target_label = s.scene.add_label("/target/label", "", position=(0, 0, 0.06 * size))
        self.gizmo = s.scene.add_transform_controls("/gizmo", scale=0.25 * size, depth_test=False)
        self.gizmo.on_update(self._on_gizmo)
        self._build_gui()
        cam_from, cam_at = self._camera()
        s.initial_camera.position = cam_from
        s.initial_camera.look_at = cam_at

    def _scene_size(self) -> float:
        if isinstance(self.arm, PlanarChain):
            return float(self.arm.lengths.sum())
        if isinstance(self.scenario, AmmrScenario):
            return 2.0
        return float(getattr(self.scenario, "reach", 1.0))

    def _camera(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        if self.projection == "plane":
            r = self._scene_size()
            return (0.3 * r, -1.6 * r, 1.5 * r), (0.1 * r, 0.1 * r, 0.0)
        if isinstance(self.scenario, AmmrScenario):
            return (1.7, -2.5, 1.9), (0.15, -0.4, 0.5)
        r = self._scene_size()
        return (0.9 * r, -0.85 * r, 0.7 * r), (0.1 * r, 0.0, 0.35 * r)

    def _drawing(self, name: str, ghost: int | None) -> RobotDrawing:
        robot, arm = self.scenario.robot, self.arm
        opacity = None if ghost is None else GHOST_OPACITY
        color = None if ghost is None else GHOST_RGB
        if isinstance(arm, PlanarChain) and robot is arm:
            return PlanarDrawing(self.server, arm, name, **({"color": color} if color else {}),
                                 opacity=opacity)
        if isinstance(arm, DHChain):
            return DHArmDrawing(self.server, robot, name, **({"color": color} if color else {}),
                                opacity=opacity)
        if isinstance(arm, UrdfChain):
            return UrdfDrawing(self.server, robot, self._model, name,
                               None if ghost is None else (OK_RGB, FAIL_RGB), GHOST_OPACITY)
        raise RobkinetError(f"robkinet view cannot draw a {type(arm).__name__} robot")

    def _build_gui(self) -> None:
        gui, scn = self.server.gui, self.scenario
        title = self.scenario.robot.name if scn.name.startswith("urdf:") else scn.name
        gui.add_markdown(f"**{title}** — {self.sampler.label} "
                         f"({self.sampler.heads} head{'s' if self.sampler.heads > 1 else ''}). "
                         + {"plane": "Drag the gizmo: the target is its projection on z = 0.",
                            "tool-down": "Drag the gizmo: a bolt pose, tool pointing down "
                                         "(only its yaw counts).",
                            "pose": "Drag or turn the gizmo: the target pose."}[self.projection])
        self.gui_refine = gui.add_checkbox("refine (Levenberg–Marquardt)", initial_value=self.refine)
        self.gui_refine.on_update(lambda _: self._set_refine(self.gui_refine.value))
        if self.max_alternatives:
            self.gui_alternatives = gui.add_slider("alternatives", min=0, max=self.max_alternatives,
                                                   step=1, initial_value=self.alternatives)
            self.gui_alternatives.on_update(
                lambda _: self._set_alternatives(int(self.gui_alternatives.value)))
        else:
            self.gui_alternatives = None
            gui.add_markdown("_one head, deterministic: no alternatives_")
        self.gui_random = gui.add_button("random reachable target")
        self.gui_random.on_click(lambda _: self.random_target(background=True))
        self.gui_status = gui.add_markdown("")
        self.gui_latency = gui.add_markdown("")

    # -- controls --------------------------------------------------------------------------
    def _set_refine(self, value: bool) -> None:
        self.refine = bool(value)
        self._reanswer()

    def _set_alternatives(self, k: int) -> None:
        self.alternatives = max(0, min(int(k), self.max_alternatives))
        self._reanswer()

    def _reanswer(self) -> None:
        if self.last_answer is not None:
            self.request(self.last_answer.target, move_gizmo=False)

    def random_target(self, background: bool = False) -> torch.Tensor:
        """Answer a random reachable target (``scenario.sample_targets`` with a random seed),
        moving the gizmo there; returns it. ``background=True`` queues it like a gizmo move."""
        T = self.scenario.sample_targets(1, seed=self._rng.randrange(2**31), dtype=torch.float64)
        if background:
            self.request(T, move_gizmo=True)
        else:
            self.update(T, move_gizmo=True)
        return T

    def _on_gizmo(self, event) -> None:
        T = self.target_from_gizmo()
        self.request(T, move_gizmo=False)
        if getattr(event, "phase", "update") == "end" and self.projection != "pose":
            self._place_gizmo(T)  # show where the projected target is once the drag ends

    def target_from_gizmo(self) -> torch.Tensor:
        """The gizmo's pose as a target ``(1, 4, 4)`` (float64, projected for the scenario)."""
        import viser.transforms as vtf

        T = np.eye(4)
        T[:3, :3] = vtf.SO3(np.asarray(self.gizmo.wxyz, dtype=np.float64)).as_matrix()
        T[:3, 3] = self.gizmo.position
        return self.project(T)

    def update_from_gizmo(self) -> Answer:
        """Answer the gizmo's current pose now (what a drag does, without the queue)."""
        return self.update(self.target_from_gizmo(), move_gizmo=False)

    def project(self, T) -> torch.Tensor:
        """A pose ``(4, 4)`` or ``(1, 4, 4)`` as this scenario's target ``(1, 4, 4)`` float64:
        planar2 → the position on z = 0, turned by the pose's yaw; AMMR → the position with the
        tool pointing down at the pose's yaw; otherwise unchanged."""
        T = torch.as_tensor(np.asarray(T, dtype=np.float64)).reshape(-1, 4, 4)
        if T.shape[0] != 1:
            raise InvalidInputError(f"target: expected one pose (4, 4), got {tuple(T.shape)}")
        if self.projection == "pose":
            return T.clone()
        R, p = T[0, :3, :3], T[0, :3, 3].clone()
        x = R[:2, 0] if float(R[:2, 0].norm()) > 1e-6 else torch.stack([R[1, 1], -R[0, 1]])
        yaw = torch.atan2(x[1], x[0])
        if self.projection == "plane":
            p[2] = 0.0
            R = rot_z(yaw)
        else:
            R = rot_z(yaw) @ rot_x(torch.tensor(math.pi, dtype=torch.float64))
        return make_transform(R, p)[None]

    def _place_gizmo(self, T: torch.Tensor) -> None:
        M = T[0].numpy()
        self.gizmo.wxyz = wxyz_of(M[:3, :3])
        self.gizmo.position = M[:3, 3]

    # -- answering -------------------------------------------------------------------------
    def request(self, T, move_gizmo: bool = False) -> None:
        """Answer ``T`` soon: the latest request wins while an update is running (a drag sends
        many poses; only the newest is worth answering)."""
        with self._pending_lock:
            self._pending = (T, move_gizmo)
        while True:
            if not self._busy.acquire(blocking=False):
                return  # the running worker picks it up
            try:
                while True:
                    with self._pending_lock:
                        job, self._pending = self._pending, None
                    if job is None:
                        break
                    try:
                        self.update(*job)
                    except RobkinetError as exc:
                        self.gui_status.content = f"**error**: {exc}"
            finally:
                self._busy.release()
            with self._pending_lock:
                if self._pending is None:
                    return

    def update(self, T, move_gizmo: bool = True) -> Answer:
        """Answer target ``T`` ((4, 4) or (1, 4, 4), projected for the scenario), move the robot
        to the answer and the ghosts to the alternatives, refresh the labels; returns the
        :class:`Answer` (also ``last_answer``)."""
        T = self.project(T)
        with self._lock:
            answer = self.answer(T, self.alternatives, self.refine)
            self._show(answer, move_gizmo)
            self.last_answer = answer
        return answer

    def answer(self, T: torch.Tensor, k: int, refine: bool) -> Answer:
        """The sampler's answer to ``T (1, 4, 4)`` with ``k`` alternatives, checked; draws nothing."""
        scn, sampler = self.scenario, self.sampler
        t0 = time.perf_counter()
        q, _ = sampler.sample(T, refine=refine)
        alts = None
        if k > 0:
            alts, _ = sampler.sample_many(T, k, refine=refine)
        latency = time.perf_counter() - t0
        q = q.to(torch.float64)
        with torch.no_grad():
            res = scn.check(q, T)
            full = scn.full_configuration(q, T)
            others: list[Alternative] = []
            if alts is not None:
                qk = alts[0].to(torch.float64)
                Tk = T.expand(len(qk), 4, 4)
                res_k = scn.check(qk, Tk)
                full_k = scn.full_configuration(qk, Tk)
                reasons = res_k.reasons()
                others = [Alternative(qk[i].numpy().copy(), full_k[i].numpy().copy(),
                                      bool(res_k.ok[i]), float(res_k.position_error[i]),
                                      float(res_k.rotation_error[i]), reasons[i],
                                      _colliding_pair(res_k, i))
                          for i in range(len(qk))]
        return Answer(q[0].numpy().copy(), full[0].numpy().copy(), bool(res.ok[0]),
                      float(res.position_error[0]), float(res.rotation_error[0]), res.reasons()[0],
                      _colliding_pair(res, 0), target=T, alternatives=tuple(others),
                      latency_s=latency, refine=refine)

    def _show(self, a: Answer, move_gizmo: bool) -> None:
        M = a.target[0].numpy()
        self.target_frame.wxyz = wxyz_of(M[:3, :3])
        self.target_frame.position = M[:3, 3]
        if move_gizmo:
            self._place_gizmo(a.target)
        self.robot.show(a.full_config)
        self.target_label.text = f"answer: {a.summary()}"
        if a.alternatives:
            tools = self.scenario.robot.forward(torch.as_tensor(
                np.stack([x.full_config for x in a.alternatives])))[..., :3, 3].numpy()
        for i, ghost in enumerate(self.ghosts):
            shown = i < len(a.alternatives)
            for h in (ghost, self.ghost_tools[i], self.ghost_labels[i]):
                h.visible = shown
            if not shown:
                continue
            alt = a.alternatives[i]
            ghost.show(alt.full_config)
            # the alternative that is the answer itself would only tint the robot: label only
            ghost.visible = not np.allclose(alt.full_config, a.full_config, rtol=0, atol=1e-9)
            ghost.set_color(OK_RGB if alt.ok else FAIL_RGB)
            self.ghost_tools[i].color = OK_RGB if alt.ok else FAIL_RGB
            self.ghost_tools[i].position = tools[i]
            # stacked a little apart: ghosts' elbows are often close to each other
            at = ghost.anchor if ghost.visible else self.robot.anchor
            self.ghost_labels[i].position = at + np.array([0.0, 0.0, self._label_step * i])
            self.ghost_labels[i].text = f"#{i + 1} {alt.summary()}"
        self.gui_status.content = self._status(a)
        k = len(a.alternatives)
        self.gui_latency.content = (f"answer latency **{1e3 * a.latency_s:.1f} ms** (sample"
                                    + (f" + {k} alternatives" if k else "")
                                    + (", refined" if a.refine else "") + ")")

    def _status(self, a: Answer) -> str:
        names = self.scenario.robot.joint_names
        joints = ", ".join(f"{n} {v:+.3f}" for n, v in zip(names, a.full_config, strict=True))
        lines = [f"**{'ok' if a.ok else 'FAILED'}**: position error {1e3 * a.position_error:.3f} mm, "
                 f"rotation error {math.degrees(a.rotation_error):.3f}°"
                 + ("" if a.ok else f" ({a.reason})"), "", f"`{joints}`"]
        if a.alternatives:
            lines += ["", "| # | check | mm | deg |", "|---|---|---|---|"]
            lines += [f"| {i + 1} | {'ok' if x.ok else 'failed'} | {1e3 * x.position_error:.2f} | "
                      f"{math.degrees(x.rotation_error):.2f} |" for i, x in enumerate(a.alternatives)]
        return "\n".join(lines)

    # -- running ---------------------------------------------------------------------------
    def run(self) -> None:
        """Serve until :meth:`stop` (another thread) or Ctrl-C (``KeyboardInterrupt`` raised)."""
        while not self._stopped.wait(0.25):
            pass

    def stop(self) -> None:
        """Stop serving (idempotent); a server passed in by the caller is left running."""
        if self._stopped.is_set():
            return
        self._stopped.set()
        if self._own_server:
            with contextlib.redirect_stdout(io.StringIO()):  # viser's "Server stopped" note
                self.server.stop()


def _colliding_pair(res, i: int) -> str | None:
    """Row ``i``'s colliding pair in a ``CheckResult``, or ``None`` when it is collision-free
    (or the scenario checks no collisions)."""
    if res.collision_free is None or bool(res.collision_free[i]):
        return None
    return res.collision_pair[i]


def serve(sampler, host: str = "127.0.0.1", port: int = 8080, *, refine: bool = True,
          alternatives: int | None = None) -> int:
    """Serve a :class:`SamplerView` of ``sampler`` on ``host:port`` until Ctrl-C; returns 0."""
    # a probe that connects and hangs up (a port check, a scanner) is not worth a traceback
    logging.getLogger("websockets.server").setLevel(logging.CRITICAL)
    view = SamplerView(sampler, host, port, refine=refine, alternatives=alternatives)
    try:
        moved = f" (port {port} was taken)" if port and view.port != port else ""
        print(f"robkinet view: {view.scenario.name} on {view.url}{moved}; Ctrl-C to stop", flush=True)
        view.run()
    except KeyboardInterrupt:
        pass
    finally:
        view.stop()
    print("robkinet view: stopped", file=sys.stderr)
    return 0
