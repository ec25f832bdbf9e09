"""The editor's web page, drawn with viser (a 3D viewer whose web client ships inside its wheel,
so the page works with no network: no CDN, no environment maps fetched).

This module only turns browser events into :class:`~.session.EditSession` calls and draws the
result; the rules live in the session. Imported only by ``landmarks edit`` (optional extra
``[edit]``).
"""

from __future__ import annotations

import contextlib
import html
import io
import threading
from collections.abc import Callable

import numpy as np

from ...errors import FmcError
from ...mpeg4.fdps import FDPS
from ..io import REQUIRED_FDPS
from . import views
from .session import MIRROR_PAIRS, EditSession, Finding

Proposal = tuple[dict[str, int], tuple[str, ...]]  # detected FDP -> vertex, FDPs not placed
_GREY = (205, 200, 195)
_COLOURS = {
    "required": (215, 40, 40),  # placed required FDP
    "optional": (40, 110, 230),  # placed optional FDP
    "failing": (230, 0, 210),  # named by a check
    "selected": (255, 190, 0),
}
_STATE_COLOURS = {"placed": "#1a7f37", "missing": "#9a6700", "failing": "#cf222e"}


def _viser():
    try:
        import viser
    except ImportError:
        raise FmcError("the landmark editor needs the [edit] extra: pip install "
                       "'fmc-pipeline[edit]'") from None
    return viser


class EditorPage:
    """One viser server showing one :class:`EditSession`; ``url`` is where to point a browser.

    detector : None, or a function () -> (points, missing, detected_by) proposing FDP ->
        vertex for the whole face, naming the FDPs it could not place and itself (what the
        saved file's ``detected_by`` says; :func:`.detector_for`).
    """

    def __init__(self, session: EditSession, *, title: str, host: str = "127.0.0.1",
                 port: int = 8080, detector: Callable[[], Proposal] | None = None):
        viser = _viser()
        self.session = session
        self.detector = detector
        self._lock = threading.RLock()
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner regardless
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        # The page never leaves this machine: no share tunnel, even if a client asks for one.
        self.server.request_share_url = lambda *args, **kwargs: None
        self.url = f"http://{host}:{self.server.get_port()}/"
        scene, gui = self.server.scene, self.server.gui
        scene.configure_environment_map(None)  # drei's presets download HDR files from a CDN
        scene.set_up_direction("+y")
        scene.world_axes.visible = False
        gui.configure_theme(control_width="large", show_logo=False,
                            show_share_button=False)  # "share" opens a tunnel to the internet
        gui.main_panel.dock_right()  # beside the 3D view, not over it
        points = session.points
        self._size = float(np.ptp(points, axis=0).max()) or 1.0
        first = views.front(points)
        self.server.initial_camera.position = first.position
        self.server.initial_camera.look_at = first.look_at
        self.server.initial_camera.up = first.up
        self.server.initial_camera.fov = first.fov
        self.mesh = scene.add_mesh_simple("/face", points.astype(np.float32),
                                          session.triangles.astype(np.uint32), color=_GREY,
                                          side="double")
        self.mesh.on_click(self._on_mesh_click)

        gui.add_markdown(f"**{html.escape(title)}**  \n{len(points)} vertices; saves to "
                         f"`{session.output}`")
        self.selector = gui.add_dropdown("Feature point", session.fdps,
                                         initial_value=self._first_missing())
        self.selector.on_update(lambda _: self.refresh())
        self.about = gui.add_markdown("")
        with gui.add_folder("Edit"):
            self.undo_button = gui.add_button("Undo")
            self.undo_button.on_click(lambda _: self._do(self._undo))
            self.mirror_button = gui.add_button("Mirror to the other side")
            self.mirror_button.on_click(lambda _: self._do(self._mirror))
            self.remove_button = gui.add_button("Remove point")
            self.remove_button.on_click(lambda _: self._do(self._remove))
            if detector is not None:
                self.detect_button = gui.add_button("Detect all points")
                self.detect_button.on_click(lambda _: self._do(self._detect))
            self.save_button = gui.add_button("Save", color="green")
            self.save_button.on_click(lambda _: self._do(self._save))
        self.status = gui.add_markdown("Select a feature point, then click the mesh.")
        self.view_buttons = gui.add_button_group("View", ("Front", "Side", "Eyes", "Mouth"))
        self.view_buttons.on_click(lambda event: self._view(event.target.value))
        self.contours_box = gui.add_checkbox("Show contours", initial_value=False)
        self.contours_box.on_update(lambda _: self.refresh())
        self.findings_html = gui.add_html("")
        self.list_html = gui.add_html("")
        self.refresh()

    # -- events -------------------------------------------------------------------------------
    def _do(self, action: Callable[[], str]) -> None:
        """Run an edit; its outcome, or the error it raised, goes to the status line."""
        with self._lock:
            try:
                message = action()
            except FmcError as error:
                message = f"**Not done:** {html.escape(error.bare_message)}"
            self.status.content = message
            self.refresh()

    def _on_mesh_click(self, event) -> None:
        def place() -> str:
            fdp = self.selector.value
            vertex = self.session.pick(event.ray_origin, event.ray_direction)
            if vertex is None:
                return "The click missed the mesh."
            self.session.place(fdp, vertex)
            return f"{fdp} placed on vertex {vertex}."
        self._do(place)

    def _undo(self) -> str:
        return "Undone." if self.session.undo() else "Nothing to undo."

    def _mirror(self) -> str:
        fdp = self.selector.value
        other, vertex = self.session.mirror(fdp)
        return f"{fdp} mirrored: {other} placed on vertex {vertex}."

    def _remove(self) -> str:
        fdp = self.selector.value
        if fdp not in self.session.landmarks:
            return f"{fdp} is not placed."
        self.session.remove(fdp)
        return f"{fdp} removed."

    def _detect(self) -> str:
        self.status.content = "Detecting (a few seconds)..."
        proposal, missing, detected_by = self.detector()
        self.session.replace_all(proposal, detected_by)
        unplaced = f" It could not place {', '.join(missing)}." if missing else ""
        return (f"Detected {len(proposal)} points: review them; Undo takes the whole proposal "
                f"back.{unplaced}")

    def _save(self) -> str:
        path = self.session.save()
        errors = sum(f.severity == "error" for f in self.session.findings())
        tail = f" It still fails {errors} check(s)." if errors else ""
        return f"Saved {len(self.session.landmarks)} points to `{path}`.{tail}"

    def _view(self, name: str) -> None:
        points, landmarks = self.session.points, self.session.landmarks
        view = {"Front": lambda: views.front(points), "Side": lambda: views.side(points),
                "Eyes": lambda: views.eyes(points, landmarks),
                "Mouth": lambda: views.mouth(points, landmarks)}[name]()
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.up_direction = view.up
                client.camera.fov = view.fov
                client.camera.position = view.position
                client.camera.look_at = view.look_at

    # -- drawing ------------------------------------------------------------------------------
    def _first_missing(self) -> str:
        for fdp in self.session.fdps:
            if fdp in REQUIRED_FDPS and fdp not in self.session.landmarks:
                return fdp
        return self.session.fdps[0]

    def refresh(self) -> None:
        """Redraw markers, contours, the FDP list and the findings from the session."""
        with self._lock, self.server.atomic():
            session = self.session
            findings = session.findings()
            selected = self.selector.value
            self._draw_markers(findings, selected)
            self._draw_contours()
            self.about.content = self._describe(selected, findings)
            self.findings_html.content = self._findings_table(findings)
            self.list_html.content = self._fdp_table(findings)
            self.mirror_button.disabled = selected not in MIRROR_PAIRS

    def _draw_markers(self, findings: list[Finding], selected: str) -> None:
        scene = self.server.scene
        scene.remove_by_name("/markers")
        landmarks = self.session.landmarks
        if not landmarks:
            return
        fdps = list(landmarks)
        failing = {f for finding in findings for f in finding.fdps}
        colours = [_COLOURS["selected"] if f == selected else _COLOURS["failing"]
                   if f in failing else _COLOURS["required" if f in REQUIRED_FDPS
                                                 else "optional"] for f in fdps]
        positions = self.session.lifted([landmarks[f] for f in fdps])
        scene.add_point_cloud("/markers/points", positions.astype(np.float32),
                              np.array(colours, dtype=np.uint8), point_size=self._size / 90,
                              point_shape="circle")
        for fdp, position in zip(fdps, positions):
            mark = "*" if fdp in REQUIRED_FDPS else ""
            scene.add_label(f"/markers/label_{fdp.replace('.', '_')}", f"{fdp}{mark}",
                            position=tuple(map(float, position)), font_screen_scale=0.7,
                            anchor="bottom-left")

    def _draw_contours(self) -> None:
        scene = self.server.scene
        scene.remove_by_name("/contours")
        if not self.contours_box.value:
            return
        paths, notes = self.session.contours()
        for name, path in paths.items():
            segments = np.stack([path[:-1], path[1:]], axis=1).astype(np.float32)
            colour = (0, 150, 80) if name.endswith("upper") else (0, 90, 200)
            scene.add_line_segments(f"/contours/{name.replace('.', '_')}", segments, colour,
                                    thickness=3.0, thickness_units="screen")
        self._contour_notes = notes

    def _describe(self, fdp: str, findings: list[Finding]) -> str:
        info = FDPS[fdp]
        role = "required" if fdp in REQUIRED_FDPS else "optional"
        where = (f"on vertex {self.session.landmarks[fdp]}" if fdp in self.session.landmarks
                 else "not placed: click the mesh to place it")
        lines = [f"**{fdp}** {html.escape(info.description)} ({role}); {where}."]
        if self.contours_box.value:
            lines += [f"- {html.escape(note)}" for note in getattr(self, "_contour_notes", [])]
        return "  \n".join(lines)

    @staticmethod
    def _findings_table(findings: list[Finding]) -> str:
        if not findings:
            return "<div class='fmc-findings'><b>Checks:</b> all pass.</div>"
        rows = "".join(
            f"<li style='color:{'#cf222e' if f.severity == 'error' else '#9a6700'}'>"
            f"{f.severity}: {html.escape(f.message)}</li>" for f in findings)
        return f"<div class='fmc-findings'><b>Checks:</b><ul>{rows}</ul></div>"

    def _fdp_table(self, findings: list[Finding]) -> str:
        rows = []
        for fdp in self.session.fdps:
            state = self.session.state(fdp, findings)
            mark = "*" if fdp in REQUIRED_FDPS else ""
            vertex = self.session.landmarks.get(fdp, "")
            rows.append(f"<tr data-fdp='{fdp}' data-state='{state}'><td>{fdp}{mark}</td>"
                        f"<td style='color:{_STATE_COLOURS[state]}'>{state}</td>"
                        f"<td>{vertex}</td><td>{html.escape(FDPS[fdp].description)}</td></tr>")
        return ("<table class='fmc-fdps' style='font-size:0.8em'><tr><th>FDP</th><th>state</th>"
                "<th>vertex</th><th>what</th></tr>" + "".join(rows) + "</table>"
                "<div style='font-size:0.8em'>* required for a run</div>")

    def stop(self) -> None:
        with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
            self.server.stop()
