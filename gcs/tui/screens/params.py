"""The parameter screen: every vehicle parameter with unit, range and description (protocol.params).

Enter edits the highlighted parameter: PARAM_SET goes out, the row shows "sent", then
the vehicle's answer (its PARAM_VALUE): accepted, or refused in red with the reason
the vehicle gave in STATUSTEXT.
"""

from __future__ import annotations

from typing import cast

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import Screen
from textual.widgets import DataTable, Footer, Input, Static

from gcs.tui.model import GroundStation, ParamRow, ParamState
from protocol.params import PARAM_SPECS, PARAMS


def _fmt(v: float | None) -> str:
    return "--" if v is None else f"{v:.7g}"


COLUMNS = ("Parameter", "Value", "Unit", "Range", "Default", "Answer", "Description")


class ParamsScreen(Screen):
    """All parameters (Enter edits, / filters, F5 re-reads the table from the vehicle)."""

    BINDINGS = [
        Binding("e", "edit", "Edit", key_display="Enter/e"),
        Binding("slash", "filter", "Filter", key_display="/"),
        Binding("ctrl+r", "reload", "Re-read", key_display="ctrl+r"),
        Binding("escape", "leave", "Back", show=False),
    ]

    DEFAULT_CSS = """
    ParamsScreen #filter { height: 3; display: none; }
    ParamsScreen #filter.visible { display: block; }
    ParamsScreen DataTable { height: 1fr; }
    ParamsScreen #detail { height: 3; background: $boost; padding: 0 1; }
    """

    @property
    def station(self) -> GroundStation:
        """The app's model (gcs.tui.model)."""
        return cast(GroundStation, self.app)

    def __init__(self) -> None:
        super().__init__(name="params", id="params")
        self.filter_text = ""

    def compose(self) -> ComposeResult:
        yield Input(placeholder="filter by name, group or description (Esc clears)", id="filter")
        yield DataTable(id="table", cursor_type="row", zebra_stripes=True)
        yield Static("", id="detail")
        yield Footer()

    def on_mount(self) -> None:
        t = self.query_one(DataTable)
        t.add_column("Parameter", key="name", width=16)
        t.add_column("Value", key="value", width=11)
        t.add_column("Unit", key="unit", width=9)
        t.add_column("Range", key="range", width=16)
        t.add_column("Default", key="default", width=9)
        t.add_column("Answer", key="answer", width=12)
        t.add_column("Description", key="desc")
        self._fill()
        t.focus()

    def _names(self) -> list[str]:
        f = self.filter_text.lower()
        out = []
        for s in PARAM_SPECS:
            if not f or f in s.name.lower() or f in s.group.lower() or f in s.description.lower():
                out.append(s.name)
        return out

    def _fill(self) -> None:
        t = self.query_one(DataTable)
        t.clear()
        rows = self.station.param_rows
        for name in self._names():
            s = PARAMS[name]
            r = rows.setdefault(name, ParamRow())
            t.add_row(s.name, self._value_cell(r), s.unit, s.range_text(), _fmt(s.default), self._answer_cell(r),
                      s.description, key=name)
        self._show_detail()

    @staticmethod
    def _value_cell(r: ParamRow) -> Text:
        return Text(_fmt(r.value), style="bold red" if r.state is ParamState.REFUSED else "", justify="right")

    @staticmethod
    def _answer_cell(r: ParamRow) -> Text:
        if r.state is ParamState.REFUSED:
            return Text(f"REFUSED {_fmt(r.requested)}", style="bold white on red")
        if r.state is ParamState.ACCEPTED:
            return Text("accepted", style="green")
        if r.state is ParamState.SENT:
            return Text(f"sent {_fmt(r.requested)}", style="yellow")
        return Text("")

    def update_param(self, name: str) -> None:
        """The app calls this when a PARAM_VALUE or a PARAM_SET answer arrived."""
        if not self.is_mounted or name not in PARAMS:
            return
        t = self.query_one(DataTable)
        r = self.station.param_rows.setdefault(name, ParamRow())
        try:
            t.update_cell(name, "value", self._value_cell(r))
            t.update_cell(name, "answer", self._answer_cell(r))
        except Exception:  # the row is filtered out
            return
        self._show_detail()

    def _current(self) -> str | None:
        t = self.query_one(DataTable)
        if t.row_count == 0:
            return None
        try:
            return t.coordinate_to_cell_key(t.cursor_coordinate).row_key.value
        except Exception:
            return None

    @on(DataTable.RowHighlighted)
    def _highlighted(self) -> None:
        self._show_detail()

    def _show_detail(self) -> None:
        name = self._current()
        detail = self.query_one("#detail", Static)
        if name is None:
            detail.update("no parameter matches the filter")
            return
        s = PARAMS[name]
        r = self.station.param_rows.get(name, ParamRow())
        line = Text()
        line.append(f"{s.name}", "bold")
        line.append(f" = {_fmt(r.value)} {s.unit}".rstrip()
                    + f"   range {s.range_text()}   default {_fmt(s.default)}\n")
        line.append(s.description)
        if r.state is ParamState.REFUSED:
            line.append("\n")
            line.append(f"refused {_fmt(r.requested)}: {r.reason or 'the vehicle kept its value'}", "bold red")
        elif r.state is ParamState.ACCEPTED:
            line.append("\n")
            line.append(f"accepted: the vehicle reports {_fmt(r.value)}", "green")
        elif r.state is ParamState.SENT:
            line.append("\n")
            line.append(f"PARAM_SET {_fmt(r.requested)} sent, waiting for PARAM_VALUE", "yellow")
        detail.update(line)

    # --- actions ----------------------------------------------------------------------------

    def action_edit(self) -> None:
        name = self._current()
        if name is None:
            return
        from gcs.tui.screens.dialogs import ParamEditor

        r = self.station.param_rows.setdefault(name, ParamRow())

        def chosen(value: float | None) -> None:
            if value is None:
                return
            r.state, r.requested, r.reason = ParamState.SENT, value, ""
            self.update_param(name)
            self.station.engine.set_param(name, value)

        self.app.push_screen(ParamEditor(PARAMS[name], r.value), chosen)

    @on(DataTable.RowSelected)
    def _selected(self) -> None:
        self.action_edit()

    def action_filter(self) -> None:
        f = self.query_one("#filter", Input)
        f.add_class("visible")
        f.focus()

    @on(Input.Changed, "#filter")
    def _filter_changed(self, ev: Input.Changed) -> None:
        self.filter_text = ev.value.strip()
        self._fill()

    @on(Input.Submitted, "#filter")
    def _filter_done(self) -> None:
        self.query_one(DataTable).focus()

    def action_leave(self) -> None:
        f = self.query_one("#filter", Input)
        if f.has_class("visible"):
            f.value = ""
            f.remove_class("visible")
            self.query_one(DataTable).focus()
        else:
            self.station.switch_to("fly")

    def action_reload(self) -> None:
        self.station.engine.fetch_params()
