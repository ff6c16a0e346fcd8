"""The fly screen: status bar, live plots, the vehicle's messages, and the flying keys."""

from __future__ import annotations

from dataclasses import replace
from typing import cast

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.screen import Screen
from textual.widgets import Footer

from gcs.engine.rules import LINK_CYCLE
from gcs.tui.keys import FAILURE_KEYS
from gcs.tui.model import GroundStation
from gcs.tui.widgets.logpane import LogPane
from gcs.tui.widgets.plots import GROUPS, TelemetryPlots
from gcs.tui.widgets.status import StatusBar

STEP_SIZES_DEG = (1.0, 2.0, 5.0, 10.0, 15.0)
REF_LIMIT_DEG = 30.0

_ref = Binding.Group("Reference")
_dist = Binding.Group("Disturb")
_scen = Binding.Group("Scenario")

#: (key, action, description, shown in the footer, group) -- the help screen lists them all.
FLY_KEYS: list[BindingType] = [
    Binding("a", "arm", "Arm/Disarm"),
    Binding("1", "scenario('paper-1')", "Paper 1", group=_scen),
    Binding("2", "scenario('paper-2')", "Paper 2", group=_scen),
    Binding("3", "scenario('paper-3')", "Paper 3", group=_scen),
    Binding("o", "scenario_file", "Scenario file", show=False),
    Binding("s", "stop", "Stop"),
    Binding("left", "ref(0, -1)", "Roll -", show=False),
    Binding("right", "ref(0, 1)", "Roll +", show=False),
    Binding("up", "ref(1, 1)", "Pitch +", show=False),
    Binding("down", "ref(1, -1)", "Pitch -", show=False),
    Binding("left_square_bracket", "ref(2, -1)", "Yaw -", show=False, key_display="["),
    Binding("right_square_bracket", "ref(2, 1)", "Yaw +", show=False, key_display="]"),
    Binding("l", "level", "Level", show=False),
    Binding("plus,equals_sign", "step_size(1)", "Step +", show=False, key_display="+"),
    Binding("minus", "step_size(-1)", "Step -", show=False, key_display="-"),
    Binding("r", "disturb('roll_weight')", "Roll wt", group=_dist),
    Binding("p", "disturb('pitch_weight')", "Pitch wt", group=_dist),
    Binding("g", "disturb('gust')", "Gust", group=_dist),
    Binding("c", "disturb('clear')", "Clear", group=_dist),
    *FAILURE_KEYS,
    Binding("t", "controller", "Ctrl"),
    Binding("R", "record", "Rec", key_display="R"),
    Binding("v", "view", "View", show=False),
    Binding("x", "axis", "Axis", show=False),
    Binding("comma", "window(-1)", "Window -", show=False, key_display=","),
    Binding("full_stop", "window(1)", "Window +", show=False, key_display="."),
]


class FlyScreen(Screen):
    """Live flying (see FLY_KEYS; F1 or ? lists every key)."""

    BINDINGS = FLY_KEYS

    @property
    def station(self) -> GroundStation:
        """The app's model (gcs.tui.model)."""
        return cast(GroundStation, self.app)

    def __init__(self) -> None:
        super().__init__(name="fly", id="fly")
        self.step_index = 2  # 5 deg
        self.link_index = 0  # LINK_CYCLE[0] = "perfect": the next `k` sets LINK_CYCLE[1]

    def compose(self) -> ComposeResult:
        app = self.station
        yield StatusBar(id="status")
        yield TelemetryPlots(app.live_store, fps=app.plot_fps, id="plots")
        yield LogPane(id="log", clock=app.log_clock)
        yield Footer()

    def on_mount(self) -> None:
        log = self.query_one(LogPane)
        for entry in self.station.log_history[-200:]:
            log.add(*entry)
        self.update_status()

    @property
    def plots(self) -> TelemetryPlots:
        return self.query_one(TelemetryPlots)

    @property
    def step_deg(self) -> float:
        return STEP_SIZES_DEG[self.step_index]

    def view_text(self) -> str:
        p = self.plots
        axis = "all" if p.focus_axis is None else ("roll", "pitch", "yaw")[p.focus_axis]
        view = f"{GROUPS[p.group_index]} " if p.layout_mode == "single" else ""
        return f"{view}win {p.window_s:g}s axis {axis} step {self.step_deg:g}\u00b0"

    def update_status(self) -> None:
        bars = self.query(StatusBar) if self.is_mounted else None
        if not bars or not self.query(TelemetryPlots):
            return  # not composed yet
        bars.first().update_status(self.station.status, self.view_text())

    # --- actions -----------------------------------------------------------------------------

    def action_arm(self) -> None:
        armed = bool(self.station.status.armed)
        self.station.engine.arm(not armed)

    def action_scenario(self, name: str) -> None:
        self.station.engine.run_scenario(name)

    def action_scenario_file(self) -> None:
        from gcs.tui.screens.dialogs import ScenarioPicker

        def chosen(path: str | None) -> None:
            if path:
                self.station.engine.run_scenario(path)

        # the folders the engine may read scenario files from (gcs --scenario-dir; default scenarios/)
        self.app.push_screen(ScenarioPicker(tuple(getattr(self.station.engine, "scenario_dirs", ("scenarios",)))),
                             chosen)

    def action_stop(self) -> None:
        self.station.engine.stop_scenario()

    def action_ref(self, axis: int, sign: int) -> None:
        ref = list(self.station.status.reference_deg)
        ref[axis] = max(-REF_LIMIT_DEG, min(REF_LIMIT_DEG, ref[axis] + sign * self.step_deg))
        self._send_reference(ref)

    def action_level(self) -> None:
        self._send_reference([0.0, 0.0, 0.0])

    def _send_reference(self, ref: list[float]) -> None:
        if self.station.engine.flying:
            self.station.engine.set_reference_deg(*ref)  # refused with a notice
            return
        self.station.engine.set_reference_deg(*ref)
        self.station.status = replace(self.station.status, reference_deg=(ref[0], ref[1], ref[2]))
        self.update_status()

    def action_step_size(self, step: int) -> None:
        self.step_index = max(0, min(len(STEP_SIZES_DEG) - 1, self.step_index + step))
        self.update_status()

    def action_disturb(self, key: str) -> None:
        self.station.engine.disturbance(key)

    def action_link_cycle(self) -> None:
        """The next named link profile (perfect, wifi, sik-57k, sik-115k, lossy-bursty, then perfect
        again), set on the vehicle by PARAM_SET of its LINK_* values."""
        self.link_index = (self.link_index + 1) % len(LINK_CYCLE)
        self.station.engine.disturbance(f"link_{LINK_CYCLE[self.link_index]}")

    def action_controller(self) -> None:
        from gcs.tui.screens.dialogs import ControllerPicker

        st = self.station.status

        def chosen(choice: tuple[str, str] | None) -> None:
            if choice is None:
                return
            kind, name = choice
            if kind == "controller":
                self.station.engine.set_controller(name)
            else:
                self.station.engine.set_preset(name)

        self.app.push_screen(ControllerPicker(st.controller, st.preset, bool(st.armed)), chosen)

    def action_record(self) -> None:
        self.station.engine.toggle_recording()

    async def action_view(self) -> None:
        await self.plots.cycle_group()
        self.update_status()

    async def action_axis(self) -> None:
        await self.plots.cycle_axis()
        self.update_status()

    def action_window(self, step: int) -> None:
        self.plots.change_window(step)
        self.update_status()
