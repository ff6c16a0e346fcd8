"""The help screen: every key of every screen, generated from the bindings themselves."""

from __future__ import annotations

from rich.table import Table
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

from gcs.tui.keys import APP_KEYS
from gcs.tui.screens.compare import CompareScreen
from gcs.tui.screens.fly import FLY_KEYS
from gcs.tui.screens.params import ParamsScreen
from gcs.tui.screens.replay import ReplayScreen

_NAMES = {"left_square_bracket": "[", "right_square_bracket": "]", "full_stop": ".", "comma": ",", "plus": "+",
          "equals_sign": "=", "minus": "-", "slash": "/", "space": "space", "left": "\u2190", "right": "\u2192",
          "up": "\u2191", "down": "\u2193", "escape": "Esc", "enter": "Enter", "delete": "Del", "home": "Home"}


LONG = {
    "help": "this help", "switch('fly')": "fly screen", "switch('params')": "parameter screen",
    "switch('replay')": "replay screen (a file picker over logs/, filtered as you type)",
    "switch('compare')": "comparison view: the flights side by side",
    "arm": "arm / disarm (manual flying; not needed for a scenario)",
    "scenario('paper-1')": "fly paper scenario 1 (step references), from disarmed: it arms the vehicle itself",
    "scenario('paper-2')": "fly paper scenario 2 (hanging weights), from disarmed: it arms the vehicle itself",
    "scenario('paper-3')": "fly paper scenario 3 (gust), from disarmed: it arms the vehicle itself",
    "scenario_file": "fly a scenario file (type to filter, Enter runs the highlighted one), from disarmed",
    "stop": "stop the scenario (disarms)",
    "ref(0, -1)": "roll reference - step", "ref(0, 1)": "roll reference + step", "ref(1, 1)": "pitch reference + step",
    "ref(1, -1)": "pitch reference - step", "ref(2, -1)": "yaw reference - step", "ref(2, 1)": "yaw reference + step",
    "level": "level reference (0, 0, 0)", "step_size(1)": "larger reference step (1, 2, 5, 10, 15 deg)",
    "step_size(-1)": "smaller reference step",
    "disturb('roll_weight')": "hang the roll weight (31010: 0.1 kg, y 0.1 m)",
    "disturb('pitch_weight')": "hang the pitch weight (31010: 0.2 kg, x 0.1 m)",
    "disturb('gust')": "fire the gust (31011: 0.60 / 0.40 N, 2 s)", "disturb('clear')": "clear the disturbances",
    "disturb('motor1_wrong')": "motor 1 at half thrust (sets SYS_FAILURE_EN = 1, then MAV_CMD_INJECT_FAILURE 420)",
    "disturb('motors_ok')": "clear the motor failures (420: SYSTEM_MOTOR OK, all)",
    "link_cycle": "next link profile: perfect, wifi, sik-57k, sik-115k, lossy-bursty (PARAM_SET of LINK_*)",
    "controller": "choose the controller / preset (PARAM_SET; refused while armed)", "record": "start / stop recording",
    "view": "next plot group (80x24 shows one)", "axis": "axes shown: all, roll, pitch, yaw",
    "window(-1)": "shorter plot window (5-120 s)", "window(1)": "longer plot window", "edit": "edit the parameter",
    "filter": "filter the table", "reload": "read the table from the vehicle again", "leave": "back",
    "play_pause": "play / pause", "speed(1)": "faster (0.25x-16x)", "speed(-1)": "slower", "seek(-5)": "back 5 s",
    "seek(5)": "forward 5 s", "step(1)": "one telemetry frame forward", "step(-1)": "one frame back",
    "event(1)": "jump to the next event", "event(-1)": "jump to the previous event", "events": "event list",
    "home": "to the start", "open": "open another recording", "clear": "forget the flights",
    "quit": "quit (asks first while armed)",
}


def _bindings(items: list) -> list[Binding]:
    """Bindings given as Binding or (key, action[, description]) tuples, as Bindings."""
    return [b if isinstance(b, Binding) else Binding(*b) for b in items]


def key_label(b: Binding) -> str:
    if b.key_display:
        return b.key_display
    keys = [k.strip() for k in b.key.split(",")]
    return "/".join(_NAMES.get(k, k.upper() if k.startswith("f") and k[1:].isdigit() else k) for k in keys)


def keymap_rows() -> list[tuple[str, str, str]]:
    """(screen, keys, what) for every binding of the app and its screens."""
    rows = []
    for screen, bindings in (("everywhere", APP_KEYS), ("fly", FLY_KEYS), ("parameters", ParamsScreen.BINDINGS),
                             ("replay", ReplayScreen.BINDINGS), ("comparison", CompareScreen.BINDINGS)):
        rows += [(screen, key_label(b), LONG.get(b.action, b.description)) for b in _bindings(bindings)]
    return rows


def keymap_text() -> str:
    """The key map as plain text (the README's)."""
    out, last = [], None
    for screen, key, what in keymap_rows():
        if screen != last:
            out.append(f"{screen}:")
            last = screen
        out.append(f"  {key:<12} {what}")
    return "\n".join(out)


class HelpScreen(ModalScreen):
    BINDINGS = [Binding("escape,f1,question_mark,q", "close", "Close")]

    def compose(self) -> ComposeResult:
        table = Table(title="Keys (Esc closes)", expand=True, show_lines=False)
        table.add_column("Screen", style="cyan", no_wrap=True)
        table.add_column("Key", style="bold", no_wrap=True)
        table.add_column("What it does")
        last = None
        for screen, key, what in keymap_rows():
            table.add_row(screen if screen != last else "", key, what)
            last = screen
        with VerticalScroll(classes="dialog help"):
            yield Static(table)
            yield Static("Scenarios (1, 2, 3, o) start from disarmed: the scenario arms the vehicle itself, "
                         "its clock starting at arming, and disarms it at the end; pressed while armed, "
                         "they are refused ('disarm first'). Manual flying: a arms, the arrows step roll and "
                         "pitch, [ and ] yaw, by the step size (+/-, shown in the status bar); l levels. "
                         "Disturbances: COMMAND_LONG 31010 (loads) and 31011 (gust); one added during a "
                         "scenario marks its flight 'by hand' on the comparison view. Controller and preset "
                         "changes go to the vehicle as PARAM_SET: it refuses them while armed and says why.")

    def action_close(self) -> None:
        self.dismiss(None)
