"""End to end in a real headless Chromium (Debian's chromium + chromium-driver, driven by selenium):
the lab's page loads and connects, the scene follows the plant (the rod's pose changes between two
screenshots), a weight slider moved in the page reaches the controller, and the page's push is
felt by the controller only through its torque sensors. Screenshots are kept as artifacts (the
path is printed)."""

from __future__ import annotations

import io
import itertools
import os
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser")
webdriver = pytest.importorskip("selenium.webdriver")

from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402

from nullspace_balance.ik.subtasks import CommandedFrameMotion  # noqa: E402
from nullspace_balance.live.lab import LabApp  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.acceptance


def _wait(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if CHROMIUM is None or CHROMEDRIVER is None:
        if os.environ.get("CI"):
            pytest.fail("CI must have chromium and chromedriver (.ci/run installs them)")
        pytest.skip(
            "chromium / chromedriver not installed (apt-get install chromium chromium-driver)"
        )
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",  # CI runs as root
        "--disable-dev-shm-usage",
        "--window-size=1280,800",
        "--use-angle=swiftshader",  # WebGL without a GPU
        "--enable-unsafe-swiftshader",
    ):
        options.add_argument(arg)
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    yield driver
    driver.quit()


def _scene_pixels(png: bytes) -> np.ndarray:
    """The 3D view left of the GUI panel and below the notifications."""
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return image[160:, :900]


def _projector(driver: object, lab: LabApp) -> Callable[[np.ndarray], np.ndarray]:
    """World point -> page pixel (relative to the canvas's centre) through the lab's camera."""
    canvas = driver.find_element(By.TAG_NAME, "canvas")  # type: ignore[attr-defined]
    H = canvas.rect["height"]
    cam = lab.server.initial_camera
    position = np.asarray(cam.position, dtype=float)
    forward = np.asarray(cam.look_at, dtype=float) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    f = 0.5 * H / np.tan(cam.fov / 2)

    def project(p: np.ndarray) -> np.ndarray:
        v = np.asarray(p) - position
        return np.array([f * (v @ right) / (v @ forward), f * (v @ down) / (v @ forward)])

    return project


def _drag_elbow_gizmo(driver: object, lab: LabApp, shots: Path) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    canvas = driver.find_element(By.TAG_NAME, "canvas")  # type: ignore[attr-defined]
    project = _projector(driver, lab)
    time.sleep(0.3)  # the gizmo sits on the elbow (scene rate)
    elbow0 = lab.session.truth.p_world_elbow_m.copy()
    y = np.array([0.0, 1.0, 0.0])  # the gizmo's y arrow, 70 % of its length from its centre
    grab = project(elbow0 + 0.7 * 0.25 * y)
    to = project(elbow0 + 0.7 * 0.25 * y + 0.15 * y)
    steps = 10
    chain = ActionChains(driver, duration=50)
    path = [np.rint(grab + (to - grab) * k / steps).astype(int) for k in range(steps + 1)]
    chain.move_to_element_with_offset(canvas, int(path[0][0]), int(path[0][1])).click_and_hold()
    for a, b in itertools.pairwise(path):
        chain.move_by_offset(int(b[0] - a[0]), int(b[1] - a[1])).pause(0.1)
    chain.perform()
    dragged = lab.teach.dragging
    time.sleep(1.5)  # held: the elbow follows the gizmo
    (shots / "lab_4_drag.png").write_bytes(driver.get_screenshot_as_png())  # type: ignore[attr-defined]
    ActionChains(driver).release().perform()
    _wait(lambda: not lab.teach.dragging, 5.0, "the gizmo's release")
    moved = lab.session.truth.p_world_elbow_m - elbow0
    assert dragged, "the page's drag did not grab the elbow gizmo"
    assert moved[1] > 0.02, f"the elbow moved {moved} m (dragged toward +y)"
    assert lab.session.controller.supervisor.reason.value == "none"
    assert float(np.max(np.abs(np.degrees(lab.session.truth.tilt_rad)))) < 3.0


def test_the_lab_in_chromium(
    browser: object, lab: LabApp, tmp_path_factory: pytest.TempPathFactory
) -> None:
    shots = tmp_path_factory.mktemp("lab_screenshots")
    print(f"\nlab screenshots: {shots}")
    driver = browser
    driver.get(lab.url)  # type: ignore[attr-defined]
    _wait(lambda: bool(lab.server.get_clients()), 30.0, "the page's websocket")
    _wait(lambda: bool(driver.find_elements(By.TAG_NAME, "canvas")), 30.0, "the 3D canvas")  # type: ignore[attr-defined]
    sliders = lambda: driver.find_elements(By.CSS_SELECTOR, "[role=slider]")  # type: ignore[attr-defined]  # noqa: E731
    _wait(lambda: len(sliders()) == 4, 30.0, "the weight sliders")

    # the scene follows the plant: restart (the rod is released at 5 deg again), film it swinging
    lab._requests.reset = True
    _wait(
        lambda: lab.session.simulated_time_s > 0 and lab.session.truth.t_s < 0.5, 10.0, "the reset"
    )
    time.sleep(0.3)
    tilt_a = np.degrees(lab.session.truth.tilt_rad)
    a = driver.get_screenshot_as_png()  # type: ignore[attr-defined]
    time.sleep(0.8)
    tilt_b = np.degrees(lab.session.truth.tilt_rad)
    b = driver.get_screenshot_as_png()  # type: ignore[attr-defined]
    (shots / "lab_1.png").write_bytes(a)
    (shots / "lab_2.png").write_bytes(b)
    assert np.linalg.norm(tilt_a - tilt_b) > 0.2  # the rod did move in the plant ...
    changed = np.any(_scene_pixels(a) != _scene_pixels(b), axis=2)
    assert changed.sum() > 200, f"{changed.sum()} scene pixels changed"  # ... and on the page

    # a weight slider moved in the page reaches the controller (the stack is rebuilt)
    def command_weight() -> float:
        for t in lab.session.controller.subtasks:
            while "inner" in vars(t):
                t = vars(t)["inner"]
            if isinstance(t, CommandedFrameMotion):
                return float(t.weight)
        return float("nan")

    w0 = command_weight()
    thumb = sliders()[0]

    def shown() -> float:  # what the page shows
        return float(thumb.get_attribute("aria-valuenow") or "nan")

    end = time.monotonic() + 60.0  # software WebGL on a loaded machine answers slowly
    while abs(shown() - w0) < 0.2 and time.monotonic() < end:
        driver.execute_script("arguments[0].focus();", thumb)  # type: ignore[attr-defined]
        thumb.send_keys(Keys.ARROW_RIGHT)  # one step (0.1) per key
        time.sleep(0.2)
    assert abs(shown() - w0) >= 0.2, f"the slider shows {shown()} (started at {w0})"
    _wait(lambda: abs(command_weight() - shown()) < 1e-9, 20.0, "the shown w1 in the controller")

    # dragging the elbow gizmo through the page moves the simulated elbow; the rod stays up
    _drag_elbow_gizmo(driver, lab, shots)

    # the push: a force on link 4 in the plant; the controller learns of it from its torque sensors
    tau_before = float(np.linalg.norm(lab.session.last_step.tau_ext_nm))  # type: ignore[union-attr]
    boxes = driver.find_elements(By.CSS_SELECTOR, "input.mantine-Checkbox-input")  # type: ignore[attr-defined]
    checkbox = next(c for c in boxes if c.is_displayed())  # "push" (the rest are hidden settings)
    checkbox.click()
    _wait(
        lambda: float(np.linalg.norm(lab.session.last_step.tau_ext_nm)) > 2.0,  # type: ignore[union-attr]
        10.0,
        "the push to show in the external torque estimate",
    )
    (shots / "lab_3_push.png").write_bytes(driver.get_screenshot_as_png())  # type: ignore[attr-defined]
    assert tau_before < 2.0
    # the overview (docs/lab.png): the panel scrolled to its top, the push on the |tau_ext| plot
    for close in driver.find_elements(By.CSS_SELECTOR, "button.mantine-Notification-closeButton"):  # type: ignore[attr-defined]
        close.click()
    status = driver.find_element(By.XPATH, "//*[contains(text(), 'real-time factor')]")  # type: ignore[attr-defined]
    driver.execute_script("arguments[0].scrollIntoView({block: 'end'});", status)  # type: ignore[attr-defined]
    time.sleep(1.0)
    (shots / "lab_overview.png").write_bytes(driver.get_screenshot_as_png())  # type: ignore[attr-defined]
    checkbox.click()
    assert lab.session.controller.supervisor.reason.value == "none"
    assert float(np.max(np.abs(np.degrees(lab.session.truth.tilt_rad)))) < 5.0  # still up

    # the three live plots are drawn (uPlot)
    assert len(driver.find_elements(By.CSS_SELECTOR, ".uplot")) == 3  # type: ignore[attr-defined]

    # LQR weights typed into the page: a valid set is designed, an invalid one refused on the page
    def field(label: str) -> object:
        tag = driver.find_element(By.XPATH, f"//label[normalize-space()='{label}']")  # type: ignore[attr-defined]
        return driver.find_element(By.ID, tag.get_attribute("for"))  # type: ignore[attr-defined]

    def type_into(label: str, text: str) -> None:
        box = field(label)
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", box)  # type: ignore[attr-defined]
        box.click()  # type: ignore[attr-defined]
        box.send_keys(Keys.CONTROL, "a")  # type: ignore[attr-defined]
        box.send_keys(text, Keys.TAB)  # type: ignore[attr-defined]

    apply = driver.find_element(By.XPATH, "//button[contains(., 'Apply LQR')]")  # type: ignore[attr-defined]
    bal = lab.session.controller.balance
    k0 = float(np.linalg.norm(bal.lqr_alpha.k))
    type_into("q_u", "1")  # ten times dearer input: smaller gains
    _wait(lambda: abs(float(lab.lqr_qu_input.value) - 1.0) < 1e-9, 20.0, "q_u = 1 on the server")
    apply.click()
    _wait(lambda: float(np.linalg.norm(bal.lqr_alpha.k)) < 0.9 * k0, 20.0, "the new LQR design")
    k1 = bal.lqr_alpha.k.copy()
    type_into("q r - r0", "0")  # the position unweighted: no stabilising design
    _wait(lambda: float(lab.lqr_inputs[2].value) == 0.0, 20.0, "q r - r0 = 0 on the server")
    apply.click()
    _wait(lambda: "refused" in driver.page_source, 20.0, "the refusal shown on the page")  # type: ignore[attr-defined]
    np.testing.assert_array_equal(bal.lqr_alpha.k, k1)  # the running design stays
    (shots / "lab_5_lqr_refused.png").write_bytes(driver.get_screenshot_as_png())  # type: ignore[attr-defined]
    assert lab.session.controller.supervisor.reason.value == "none"
