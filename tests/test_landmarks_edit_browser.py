"""The landmark editor in a real browser, used as a person would: Debian's Chromium (headless,
WebGL through SwiftShader) driven by Playwright, with the network closed to everything but the
editor's own server.

One server start and a few interactions: open the page, wait for the mesh, see the broken file's
check message, select an FDP, click a known pixel, save, and compare the file with the vertex
under that pixel computed here from the camera the test set and an independent ray cast.
"""

import io
import json
import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from playwright.sync_api import sync_playwright

from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import REQUIRED_FDPS
from fmc_pipeline.landmarks.detect import DETECTED_BY
from fmc_pipeline.landmarks.edit import detector_for, open_session, views
from fmc_pipeline.landmarks.edit.page import EditorPage
from fmc_pipeline.mpeg4.fdps import FDPS

SAMPLE = Path(__file__).resolve().parents[1] / "configs" / "sample"
CHROMIUM = "/usr/bin/chromium"
# Chromium as root in a container, offline and headless; WebGL in software (SwiftShader).
CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1280, "height": 800}


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _wait(condition, what: str, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _basis(camera: dict) -> tuple[np.ndarray, ...]:
    """Camera position and its forward, right and up unit vectors (right-handed, up kept)."""
    position, target, up = (np.array(camera[k], dtype=float) for k in ("position", "look_at",
                                                                          "up"))
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    return position, forward, right, true_up


def _ray(camera: dict, rect: dict, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
    """The view ray through CSS pixel (x, y) of a pinhole camera (vertical fov) whose image is
    the canvas ``rect``: the textbook construction, written here apart from the editor."""
    position, forward, right, true_up = _basis(camera)
    ndc_x = (x - rect["x"]) / rect["width"] * 2 - 1
    ndc_y = 1 - (y - rect["y"]) / rect["height"] * 2
    half = np.tan(camera["fov"] / 2)
    direction = forward + ndc_x * half * rect["width"] / rect["height"] * right \
        + ndc_y * half * true_up
    return position, direction / np.linalg.norm(direction)


def _project(camera: dict, rect: dict, point: np.ndarray) -> tuple[float, float]:
    position, forward, right, true_up = _basis(camera)
    v = point - position
    half = np.tan(camera["fov"] / 2)
    ndc_x = (v @ right) / (v @ forward) / (half * rect["width"] / rect["height"])
    ndc_y = (v @ true_up) / (v @ forward) / half
    return (rect["x"] + (ndc_x + 1) / 2 * rect["width"],
            rect["y"] + (1 - ndc_y) / 2 * rect["height"])


def _vertex_under(points, triangles, origin, direction) -> int:
    """trimesh's pure-numpy ray/triangle test (not the embree one the editor uses): the first
    triangle hit, then its corner nearest the hit."""
    mesh = trimesh.Trimesh(points, triangles, process=False)
    hits, _, tris = trimesh.ray.ray_triangle.RayMeshIntersector(mesh).intersects_location(
        origin[None], direction[None], multiple_hits=True)
    first = int(np.argmin(np.linalg.norm(hits - origin, axis=1)))
    corners = triangles[tris[first]]
    return int(corners[np.argmin(np.linalg.norm(points[corners] - hits[first], axis=1))])


def _drawn(page, rect: dict, at: tuple[float, float]) -> bool:
    """Whether the pixel ``at`` differs from the 3D view's empty corner (the mesh is drawn)."""
    shot = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
    corner = shot.getpixel((int(rect["x"]) + 5, int(rect["y"]) + 5))
    return shot.getpixel((int(at[0]), int(at[1]))) != corner


def _state(page, fdp: str) -> str:
    return page.locator(f"tr[data-fdp='{fdp}']").get_attribute("data-state")


def _select(page, fdp: str) -> None:
    page.get_by_role("combobox", name="Feature point").click()
    page.get_by_role("option", name=fdp, exact=True).click()
    page.get_by_text(f"{fdp} {FDPS[fdp].description}").wait_for()


@pytest.fixture
def workspace(tmp_path):
    face = tmp_path / "mediapipe_face.obj"  # the mesh name the sample file records
    shutil.copy(SAMPLE / "mediapipe_face.obj", face)
    document = json.loads((SAMPLE / "mediapipe_face.landmarks.json").read_text())
    truth = dict(document["points"])
    # the mistake that once tore a mouth: inner-lip points 2.2 and 2.3 swapped
    document["points"]["2.2"], document["points"]["2.3"] = truth["2.3"], truth["2.2"]
    landmarks = tmp_path / "mediapipe_face.landmarks.json"
    landmarks.write_text(json.dumps(document))
    return face, landmarks, truth


def test_place_a_point_by_clicking_in_chromium(workspace, tmp_path):
    face, landmarks, truth = workspace
    session = open_session(face, landmarks=landmarks, output=tmp_path / "fixed.json")
    editor = EditorPage(session, title="mediapipe_face.obj", port=_free_port(),
                        detector=detector_for(session))
    outside: list[str] = []
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport=VIEWPORT)

            def local_only(route):  # the network is closed: only the editor's server answers
                url = route.request.url
                if url.startswith((editor.url, "blob:", "data:")):
                    route.continue_()
                else:
                    outside.append(url)
                    route.abort()
            page.route("**/*", local_only)
            page.goto(editor.url)

            # The broken file's message and the FDPs' states are on the page before any edit.
            page.get_by_text("2.2 (upper inner lip) is below 2.3 (lower inner lip): swapped?"
                             ).wait_for(timeout=60_000)
            assert _state(page, "2.2") == _state(page, "2.3") == "failing"
            assert _state(page, "2.1") == "placed"
            for close in page.locator(".mantine-Notification-closeButton").all():
                close.click()  # "software WebGL" notice from SwiftShader

            # Set the camera, then wait until the browser reports it back.
            client = _wait(lambda: next(iter(editor.server.get_clients().values()), None),
                           "the page to connect")
            points = session.points
            triangles = read_face(face).mesh.triangles()
            center = (points.min(axis=0) + points.max(axis=0)) / 2
            camera = {"position": center + [3.0, -2.0, 45.0], "look_at": center,
                      "up": (0.0, 1.0, 0.0), "fov": np.radians(35.0)}
            with client.atomic():
                client.camera.up_direction = camera["up"]
                client.camera.fov = camera["fov"]
                client.camera.position = camera["position"]
                client.camera.look_at = camera["look_at"]
            _wait(lambda: np.allclose(client.camera.position, camera["position"], atol=1e-3)
                  and np.allclose(client.camera.look_at, camera["look_at"], atol=1e-3)
                  and abs(client.camera.fov - camera["fov"]) < 1e-4, "the camera")
            canvas = max(page.locator("canvas").all(), key=lambda c: c.bounding_box()["width"])
            rect = canvas.bounding_box()
            assert rect["width"] > 600  # the 3D view, beside the control panel

            def click_on(vertex: int) -> int:
                """Click the pixel where ``vertex`` is seen; the vertex under that pixel, by
                the test's own ray cast from the camera it set."""
                x, y = (round(c) for c in _project(camera, rect, points[vertex]))
                assert rect["x"] < x < rect["x"] + rect["width"]
                page.mouse.click(x, y)
                origin, direction = _ray(camera, rect, x + 0.5, y + 0.5)  # the pixel's centre
                return _vertex_under(points, triangles, origin, direction)

            # The contours the cloning stage would walk through the swapped points, and the
            # picture for the README (FMC_EDITOR_SCREENSHOT=docs/images/landmarks-edit.png).
            page.get_by_label("Show contours").check()
            page.get_by_text("eye_left: no mesh boundary runs through its points").wait_for()
            _wait(lambda: _drawn(page, rect, _project(camera, rect, points[truth["2.2"]])),
                  "the mesh to be drawn")
            time.sleep(1.0)
            shot = Path(os.environ.get("FMC_EDITOR_SCREENSHOT", tmp_path / "landmarks-edit.png"))
            page.screenshot(path=str(shot))

            # Fix it as a person would: select 2.2, click the upper lip; then 2.3, the lower.
            _select(page, "2.2")
            under = click_on(truth["2.2"])
            assert under == truth["2.2"]
            page.get_by_text(f"2.2 placed on vertex {under}.").wait_for()
            page.get_by_text(f"2.2 and 2.3 on vertex {under}").wait_for()  # both on one now
            _select(page, "2.3")
            under = click_on(truth["2.3"])
            assert under == truth["2.3"]
            page.get_by_text(f"2.3 placed on vertex {under}.").wait_for()
            page.get_by_text("Checks: all pass.").wait_for()
            assert _state(page, "2.2") == _state(page, "2.3") == "placed"

            page.get_by_role("button", name="Save").click()
            page.get_by_text("Saved 57 points").wait_for()
            saved = json.loads((tmp_path / "fixed.json").read_text())
            assert saved["points"] == truth and saved["mesh"] == "mediapipe_face"

            # Undo on the page takes the last click back (the file keeps what was saved).
            page.get_by_role("button", name="Undo").click()
            page.get_by_text("Undone.").wait_for()
            page.get_by_text(f"2.2 and 2.3 on vertex {truth['2.2']}").wait_for()
            assert _state(page, "2.3") == "failing" and session.dirty

            page.get_by_role("button", name="Front").click()
            front = views.front(points)
            _wait(lambda: np.allclose(client.camera.position, front.position, atol=1e-3),
                  "the front view")

            # The detector's proposal, for review: every required point placed, the checks
            # pass, each point near the known one; Undo takes the whole proposal back.
            before, marked = dict(session.landmarks), session.detected_by
            page.get_by_role("button", name="Detect all points").click()
            page.get_by_text("review them; Undo takes the whole proposal back").wait_for(
                timeout=180_000)
            page.get_by_text("Checks: all pass.").wait_for()
            detected = dict(session.landmarks)
            assert set(REQUIRED_FDPS) <= set(detected)
            assert session.detected_by == DETECTED_BY  # a save would say they were detected
            eye_corners = np.linalg.norm(points[truth["3.7"]] - points[truth["3.12"]])
            for fdp in REQUIRED_FDPS:
                gap = np.linalg.norm(points[detected[fdp]] - points[truth[fdp]])
                assert gap < 0.25 * eye_corners, fdp
            page.get_by_role("button", name="Undo").click()
            page.get_by_text("Undone.").wait_for()
            assert session.landmarks == before and session.detected_by == marked
            browser.close()
    finally:
        editor.stop()
    assert outside == []  # nothing was fetched from anywhere but the editor
    picture = np.asarray(Image.open(shot).convert("RGB"))
    assert picture.shape == (VIEWPORT["height"], VIEWPORT["width"], 3)
    assert len(np.unique(picture.reshape(-1, 3), axis=0)) > 1000  # a shaded mesh, not a blank
