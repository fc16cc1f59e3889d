"""The course for a class on a real JupyterHub, end to end (deploy/jupyterhub/, issue 13).

One instructor and three students, real local users made from a roster by the one set-up command
(``deploy/jupyterhub/setup_hub.py``), PAM passwords it generates, the hub on 127.0.0.1 with
``LocalProcessSpawner`` (the course's ``CourseSpawner``), the proxy from npm, the idle culler:

1. the instructor releases assignment 1 through formgrader's REST API in their own server;
2. each student fetches and submits through their own server's nbgrader REST handlers (what the
   Assignment List does), one of them in Chromium through the hub's login page and the Assignment
   List; one student submits twice (first the untouched stubs, then the finished work);
3. a student's server killed mid-submit leaves no half-written submission in the exchange;
4. the instructor runs ``butterfly-edu grade collect --exchange``, ``autograde``, ``feedback`` and
   ``nbgrader release_feedback`` as their own unix user; each student fetches their feedback;
5. checked: one graded submission per student, the later one graded, the scores (10, 10, 9: one
   student answers one 1-point item wrong), nobody reads another's submission, the gradebook or
   the instructor's files (``runuser`` as each user, with positive controls), formgrader only for
   the instructor, nbgitpuller keeps a student's edit, the memory limit is enforced by the
   student's cgroup, and the hub, the proxy and every user's server stop at the end.

Timings (set-up, hub start-up, each fetch and submit, each grading step) are printed (``-s``).
Needs root (it creates users; skipped otherwise, with the reason) and ``/usr/bin/chromium``.
The course environment goes to ``/opt/butterfly-edu-hubtest`` and is kept between runs (rebuilt
only when environment.txt or the package changes), so only the first run pays for pip.
"""
from __future__ import annotations

import csv
import grp
import json
import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.browser, pytest.mark.nbgrader]

ROOT = Path(__file__).resolve().parent.parent
SETUP = ROOT / "deploy" / "jupyterhub" / "setup_hub.py"
PREFIX = Path("/opt/butterfly-edu-hubtest")
EXCHANGE = Path("/srv/butterfly-edu-hubtest/exchange")
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--headless", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
SCREENSHOTS = ROOT / "test-output" / "hub"
COURSE_ID, A1, NAME = "butterfly-edu", "a1_curve_geometry", "curve_geometry"
INSTRUCTOR = "bfehub-teach"
STUDENTS = ("bfehub-ada", "bfehub-bob", "bfehub-cyd")  # ada submits twice, bob is killed mid-submit, cyd uses Chromium
ADA, BOB, CYD = STUDENTS
MEM_LIMIT = 1 << 30
TIMINGS = {}


def _timed(label, started):
    TIMINGS[label] = time.monotonic() - started
    print(f"[hub timing] {label}: {TIMINGS[label]:.1f} s", flush=True)


def _free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _remove_users():
    """Delete the test users (and end their processes, by pid: only these users' own)."""
    import psutil

    users = (INSTRUCTOR, *STUDENTS)
    for proc in psutil.process_iter(["username"]):
        if proc.info["username"] in users:
            try:
                proc.kill()
            except psutil.Error:
                pass
    for name in users:
        subprocess.run(["userdel", "--remove", name], capture_output=True)


def _as_user(user, *command, cwd="/"):
    """Run a command as a local user (real file-system permissions), with the course environment on PATH."""
    home = pwd.getpwnam(user).pw_dir
    env = ["env", "-i", f"HOME={home}", f"USER={user}", f"PATH={PREFIX / 'venv' / 'bin'}:/usr/bin:/bin",
           "LANG=C.UTF-8"]
    return subprocess.run(["runuser", "-u", user, "--", *env, *command], capture_output=True, text=True, cwd=cwd)


def _can_read(user, path):
    return _as_user(user, "head", "-c", "1", str(path)).returncode == 0


def _can_list(user, path):
    return _as_user(user, "ls", str(path)).returncode == 0


class User:
    """One person's HTTP session with the hub: logged in through the login form, then an API token."""

    def __init__(self, hub_url, name, password):
        import requests

        self.name, self.hub_url = name, hub_url
        self.session = requests.Session()
        login = self.session.get(f"{hub_url}/hub/login", timeout=30)
        login.raise_for_status()
        xsrf = re.search(r'name="_xsrf" value="([^"]+)"', login.text).group(1)
        done = self.session.post(f"{hub_url}/hub/login?next=", data={"username": name, "password": password,
                                                                     "_xsrf": xsrf}, allow_redirects=False, timeout=60)
        assert done.status_code == 302, (name, done.status_code, done.text[:500])
        reply = self.session.post(f"{hub_url}/hub/api/users/{name}/tokens", json={"note": "test_hub"},
                                  headers={"X-XSRFToken": self.session.cookies.get("_xsrf", xsrf)}, timeout=30)
        assert reply.status_code in (200, 201), (name, reply.status_code, reply.text[:500])
        self.token = reply.json()["token"]
        self.api = requests.Session()
        self.api.headers["Authorization"] = f"token {self.token}"

    @property
    def server(self):
        return f"{self.hub_url}/user/{self.name}"

    def start_server(self, timeout=180):
        started = time.monotonic()
        reply = self.api.post(f"{self.hub_url}/hub/api/users/{self.name}/server", timeout=60)
        assert reply.status_code in (201, 202), (self.name, reply.status_code, reply.text[:500])
        while time.monotonic() - started < timeout:
            model = self.api.get(f"{self.hub_url}/hub/api/users/{self.name}", timeout=30).json()
            if model.get("servers", {}).get("", {}).get("ready"):
                _timed(f"{self.name}: server start", started)
                return
            time.sleep(0.5)
        pytest.fail(f"{self.name}'s server did not start within {timeout} s")

    def stop_server(self):
        reply = self.api.delete(f"{self.hub_url}/hub/api/users/{self.name}/server", timeout=120)
        assert reply.status_code in (202, 204), (self.name, reply.status_code, reply.text[:300])
        for _ in range(240):
            model = self.api.get(f"{self.hub_url}/hub/api/users/{self.name}", timeout=30).json()
            if "" not in model.get("servers", {}):
                return
            time.sleep(0.5)
        pytest.fail(f"{self.name}'s server did not stop")

    def nbgrader(self, action, assignment=A1, timeout=300):
        """The Assignment List's REST call (fetch, submit, fetch_feedback) on this user's server, timed."""
        started = time.monotonic()
        reply = self.api.post(f"{self.server}/assignments/{action}",
                              data={"course_id": COURSE_ID, "assignment_id": assignment}, timeout=timeout)
        _timed(f"{self.name}: {action}", started)
        assert reply.status_code == 200, (self.name, action, reply.status_code, reply.text[:1000])
        body = reply.json()
        assert body.get("success") is True, (self.name, action, body)
        return body["value"]

    def put_notebook(self, path, notebook):
        reply = self.api.put(f"{self.server}/api/contents/{path}",
                             json={"type": "notebook", "format": "json", "content": notebook}, timeout=60)
        assert reply.status_code in (200, 201), (self.name, path, reply.status_code, reply.text[:500])

    def get_notebook(self, path):
        reply = self.api.get(f"{self.server}/api/contents/{path}", params={"content": 1}, timeout=60)
        assert reply.status_code == 200, (self.name, path, reply.status_code, reply.text[:500])
        return reply.json()["content"]


def _answered(fetched, wrong_degrees_of_freedom=False):
    """The fetched student notebook with every solution cell filled from the master (the finished work)."""
    import nbformat

    master = nbformat.read(ROOT / "grader" / "source" / A1 / f"{NAME}.ipynb", as_version=4)
    solutions = {c.metadata["nbgrader"]["grade_id"]: c.source for c in master.cells
                 if c.metadata.get("nbgrader", {}).get("solution")}
    notebook = json.loads(json.dumps(fetched))
    filled = 0
    for cell in notebook["cells"]:
        grade_id = cell.get("metadata", {}).get("nbgrader", {}).get("grade_id")
        if cell.get("metadata", {}).get("nbgrader", {}).get("solution") and grade_id in solutions:
            source = re.sub(r"### (BEGIN|END) SOLUTION\n?", "", solutions[grade_id])
            if grade_id == "degrees_of_freedom" and wrong_degrees_of_freedom:
                source = "degrees_of_freedom = (2, 4)  # swapped: worth 0 of 1 point\n"
            cell["source"] = source
            filled += 1
    assert filled == len(solutions) >= 5, (filled, sorted(solutions))
    return notebook


@pytest.fixture(scope="module")
def hub(tmp_path_factory):
    if os.geteuid() != 0:
        pytest.skip("the hub test creates local users (useradd) and starts servers as them: run as root (CI does)")
    for tool in ("useradd", "userdel", "runuser", "chpasswd", "git"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is missing")
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium); CI does")
    pytest.importorskip("playwright.sync_api", reason="the pip package playwright is not installed")
    _remove_users()
    shutil.rmtree(EXCHANGE.parent, ignore_errors=True)
    for old in ("state", "etc", "material"):  # a fresh class; the environment and the proxy are kept
        shutil.rmtree(PREFIX / old, ignore_errors=True)
    roster = tmp_path_factory.mktemp("hub") / "roster.csv"
    roster.write_text("username,role\n" + f"{INSTRUCTOR},instructor\n" + "".join(f"{s},student\n" for s in STUDENTS))
    port = _free_port()
    log_path = tmp_path_factory.mktemp("hub-log") / "setup_hub.log"
    log = open(log_path, "w")
    started = time.monotonic()
    process = subprocess.Popen(
        [sys.executable, str(SETUP), str(roster), "--prefix", str(PREFIX), "--exchange", str(EXCHANGE),
         "--ip", "127.0.0.1", "--port", str(port), "--set-passwords", "--mem-limit", "1G", "--cpu-limit", "1",
         "--cull-idle", "3600"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines, ready = [], threading.Event()

    def pump():
        for line in process.stdout:
            lines.append(line)
            log.write(line)
            log.flush()
            if "the hub is up at" in line:
                ready.set()

    threading.Thread(target=pump, daemon=True).start()
    try:
        while not ready.wait(1):
            if process.poll() is not None or time.monotonic() - started > 900:
                pytest.fail("setup_hub.py did not bring the hub up:\n" + "".join(lines)[-5000:])
        _timed("set-up command until the hub answers", started)
        text = "".join(lines)
        print("".join(line for line in lines if line.startswith("[setup-hub]")), flush=True)
        hub_url = re.search(r"the hub is up at (\S+) \(start-up ([\d.]+) s\)", text)
        TIMINGS["hub start-up"] = float(hub_url.group(2))
        with open(PREFIX / "state" / "initial-passwords.csv") as handle:
            passwords = {row["username"]: row["password"] for row in csv.DictReader(handle)}
        yield {"url": hub_url.group(1), "process": process, "lines": lines, "passwords": passwords,
               "settings": json.loads((PREFIX / "etc" / "hub-settings.json").read_text()), "log": log_path}
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=90)
            except subprocess.TimeoutExpired:
                process.kill()
        log.close()
        _remove_users()


def _processes_of(users):
    import psutil

    found = []
    for proc in psutil.process_iter(["username", "cmdline", "pid"]):
        try:
            if proc.info["username"] in users or str(PREFIX) in " ".join(proc.info["cmdline"] or ()):
                found.append((proc.info["pid"], proc.info["username"], " ".join(proc.info["cmdline"] or ())[:120]))
        except Exception:  # noqa: BLE001 - a process that exits while we look
            pass
    return found


def _port_open(port):
    with socket.socket() as sock:
        sock.settimeout(1)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def _server_pid(user):
    import psutil

    for proc in psutil.process_iter(["username", "cmdline"]):
        if proc.info["username"] == user and any("jupyterhub-singleuser" in part for part in proc.info["cmdline"] or ()):
            return proc.pid
    raise AssertionError(f"no jupyterhub-singleuser process of {user}")


def _browser_student(hub, user_name):
    """A student in Chromium: the hub's login page, the nbgitpuller link, the Assignment List's Fetch."""
    from playwright.sync_api import sync_playwright

    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    playwright = sync_playwright().start()  # stopped by the caller, who goes on with the page
    browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        started = time.monotonic()
        page.goto(f"{hub['url']}/hub/login", timeout=60_000)
        page.fill("#username_input", user_name)
        page.fill("#password_input", hub["passwords"][user_name])
        page.click("#login_submit")
        page.wait_for_url(re.compile(rf".*/user/{user_name}/lab.*"), timeout=180_000)
        page.locator(".jp-LauncherCard, .jp-Launcher").first.wait_for(timeout=120_000)
        _timed(f"{user_name}: Chromium login and server start", started)
        page.screenshot(path=str(SCREENSHOTS / "01_lab_after_login.png"))

        # the nbgitpuller link printed by the set-up command
        link = re.search(r"nbgitpuller link\): (\S+)", "".join(hub["lines"])).group(1)
        started = time.monotonic()
        page.goto(link, timeout=120_000)
        page.wait_for_url(re.compile(rf".*/user/{user_name}/lab/tree/{COURSE_ID}/lectures.*"), timeout=180_000)
        _timed(f"{user_name}: nbgitpuller link in Chromium", started)
        page.screenshot(path=str(SCREENSHOTS / "02_after_nbgitpuller.png"))

        # Nbgrader > Assignment List > Fetch, as a student does
        started = time.monotonic()
        page.locator(".lm-MenuBar-itemLabel", has_text="Nbgrader").first.click()
        page.locator(".lm-Menu-itemLabel", has_text="Assignment List").first.wait_for(timeout=30_000)
        menus = page.locator(".lm-Menu-itemLabel").all_inner_texts()  # the open Nbgrader menu
        page.locator(".lm-Menu-itemLabel", has_text="Assignment List").first.click()
        fetch = page.locator("#released_assignments_list button", has_text="Fetch").first
        fetch.wait_for(timeout=120_000)
        page.screenshot(path=str(SCREENSHOTS / "03_assignment_list.png"))
        fetch.click()
        page.locator("#fetched_assignments_list", has_text=A1).first.wait_for(timeout=120_000)
        _timed(f"{user_name}: fetch in the Assignment List (Chromium)", started)
        page.screenshot(path=str(SCREENSHOTS / "04_fetched.png"))
        return page, browser, playwright, menus
    except BaseException:
        browser.close()
        playwright.stop()
        raise


def test_a_class_on_the_hub(hub):
    import requests

    url, settings, passwords = hub["url"], hub["settings"], hub["passwords"]
    inbound = EXCHANGE / COURSE_ID / "inbound"
    course = Path(pwd.getpwnam(INSTRUCTOR).pw_dir) / COURSE_ID / "grader"

    # -- the set-up: users in their groups, private homes, the exchange's modes, the roster as allowed users --
    assert sorted(passwords) == sorted((INSTRUCTOR, *STUDENTS))
    assert grp.getgrnam("butterfly-instructors").gr_mem.count(INSTRUCTOR) == 1
    assert set(STUDENTS) <= set(grp.getgrnam("butterfly-students").gr_mem)
    for name in (INSTRUCTOR, *STUDENTS):
        assert os.stat(pwd.getpwnam(name).pw_dir).st_mode & 0o777 == 0o700
    assert oct(os.stat(EXCHANGE).st_mode & 0o7777) == "0o1777"
    assert oct(os.stat(inbound).st_mode & 0o7777) == "0o3733"
    assert grp.getgrgid(os.stat(inbound).st_gid).gr_name == "butterfly-instructors"
    wrong = requests.Session()
    login = wrong.get(f"{url}/hub/login", timeout=30)
    xsrf = re.search(r'name="_xsrf" value="([^"]+)"', login.text).group(1)
    refused = wrong.post(f"{url}/hub/login", data={"username": STUDENTS[0], "password": "not-the-password",
                                                    "_xsrf": xsrf}, allow_redirects=False, timeout=60)
    assert refused.status_code != 302, "a wrong password was accepted"

    # -- everyone logs in through the login form (PAM) and starts a server --
    teach = User(url, INSTRUCTOR, passwords[INSTRUCTOR])
    ada, bob = User(url, ADA, passwords[ADA]), User(url, BOB, passwords[BOB])
    for person in (teach, ada, bob):
        person.start_server()

    # limits: the server sits in its own memory cgroup, and that cgroup really stops a memory hog
    pid = _server_pid(ADA)
    groups = Path(f"/proc/{pid}/cgroup").read_text()
    assert f"butterfly-edu/{ADA}" in groups, groups
    limit_file = next(p for p in (Path(f"/sys/fs/cgroup/memory/butterfly-edu/{ADA}/memory.limit_in_bytes"),
                                  Path(f"/sys/fs/cgroup/butterfly-edu/{ADA}/memory.max")) if p.exists())
    assert int(limit_file.read_text()) == MEM_LIMIT
    hog = subprocess.run(
        [sys.executable, "-c", f"import os; open({str(limit_file.parent / 'cgroup.procs')!r}, 'w').write(str(os.getpid())); "
         f"b = bytearray({MEM_LIMIT + (256 << 20)}); b[::4096] = b'x' * len(b[::4096]); print('survived')"],
        capture_output=True, text=True, timeout=120)
    assert hog.returncode == -signal.SIGKILL and "survived" not in hog.stdout, (hog.returncode, hog.stdout)
    # the idle culler runs as a hub service
    assert any("jupyterhub_idle_culler" in cmd for _, _, cmd in _processes_of(())), "the idle culler is not running"

    # -- formgrader and create-assignment only for the instructor --
    assert teach.api.get(f"{teach.server}/formgrader/api/status", timeout=60).status_code == 200
    assert ada.api.get(f"{ada.server}/formgrader/api/status", timeout=60).status_code == 404
    assert ada.api.get(f"{ada.server}/assignments", params={"course_id": COURSE_ID}, timeout=60).status_code == 200

    def disabled_plugins(person):
        page = person.api.get(f"{person.server}/lab", timeout=60).text
        data = json.loads(re.search(r'<script id="jupyter-config-data" type="application/json">(.*?)</script>',
                                    page, re.S).group(1))
        return set(data.get("disabledExtensions", []))

    student_plugins, teacher_plugins = disabled_plugins(ada), disabled_plugins(teach)
    for plugin in ("@jupyter/nbgrader:formgrader", "@jupyter/nbgrader:create-assignment"):
        assert plugin in student_plugins and plugin not in teacher_plugins, (plugin, student_plugins, teacher_plugins)
    assert "@jupyter/nbgrader:assignment-list" not in student_plugins
    # instructors are not admins: they cannot use a student's server
    assert teach.api.get(f"{ada.server}/api/contents", timeout=60).status_code in (403, 404, 302)

    # -- 1. the instructor releases assignment 1 through formgrader in their server --
    started = time.monotonic()
    for step in ("assign", "release"):
        reply = teach.api.post(f"{teach.server}/formgrader/api/assignment/{A1}/{step}", timeout=600)
        assert reply.status_code == 200 and reply.json().get("success"), (step, reply.status_code, reply.text[:3000])
    _timed("instructor: generate and release through formgrader", started)
    assert (EXCHANGE / COURSE_ID / "outbound" / A1 / f"{NAME}.ipynb").is_file()

    # -- 2. students fetch and submit; ada twice (stubs first, then the finished work) --
    for person in (ada, bob):
        listed = person.nbgrader("fetch")
        assert any(a["assignment_id"] == A1 and a["status"] == "fetched" for a in listed), listed
    path = f"{A1}/{NAME}.ipynb"
    stubs = ada.get_notebook(path)
    ada.nbgrader("submit")  # the untouched stubs: 0 points if they were graded
    time.sleep(1.1)  # a later timestamp for certain
    ada.put_notebook(path, _answered(stubs))
    ada.nbgrader("submit")
    bob.put_notebook(path, _answered(bob.get_notebook(path)))
    bob.nbgrader("submit")

    # cyd in Chromium: login page, nbgitpuller link, Assignment List fetch; answers saved, then Submit
    page, browser, playwright, menus = _browser_student(hub, CYD)
    try:
        cyd = User(url, CYD, passwords[CYD])
        cyd.put_notebook(path, _answered(cyd.get_notebook(path), wrong_degrees_of_freedom=True))
        started = time.monotonic()
        page.locator("#fetched_assignments_list button", has_text="Submit").first.click()
        page.locator("#submitted_assignments_list", has_text=A1).first.wait_for(timeout=120_000)
        _timed(f"{CYD}: submit in the Assignment List (Chromium)", started)
        page.screenshot(path=str(SCREENSHOTS / "05_submitted.png"))
        assert "Assignment List" in menus and not [m for m in menus if "Formgrader" in m], menus
        assert (Path(pwd.getpwnam(CYD).pw_dir) / COURSE_ID / "lectures").is_dir()  # pulled by the link
    finally:
        browser.close()
        playwright.stop()

    def submissions(student):
        """The student's own submissions in inbound (named after them and owned by them), oldest first."""
        uid = pwd.getpwnam(student).pw_uid
        return sorted(p for p in inbound.iterdir() if p.name.startswith(f"{student}+{A1}+") and p.stat().st_uid == uid)

    assert [len(submissions(s)) for s in STUDENTS] == [2, 1, 1]
    for entry in inbound.iterdir():  # private modes, the instructors' group
        assert oct(entry.stat().st_mode & 0o7777) == "0o750", entry
        assert grp.getgrgid(entry.stat().st_gid).gr_name == "butterfly-instructors"
        assert oct((entry / f"{NAME}.ipynb").stat().st_mode & 0o777) == "0o640"

    # forgeries: `nbgrader submit --student bob` run by ada is named after ada; a folder ada drops into
    # inbound under bob's name with a later time is not collected (nbgrader itself would only warn)
    ada_home = Path(pwd.getpwnam(ADA).pw_dir)
    done = _as_user(ADA, "nbgrader", "submit", A1, "--course", COURSE_ID, "--student", BOB, cwd=str(ada_home))
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(submissions(ADA)) == 3 and len(submissions(BOB)) == 1
    forged = inbound / f"{BOB}+{A1}+2099-01-01 00:00:00.000000 UTC+forged"
    assert _as_user(ADA, "cp", "-r", str(ada_home / A1), str(forged)).returncode == 0  # inbound is writable
    ada_latest = (submissions(ADA)[-1] / "timestamp.txt").read_text().strip()

    # -- 3. bob's server killed mid-submit: nothing half-written under a name that collect takes --
    bob_before = submissions(BOB)
    killed_mid_copy = False
    for size_mb in (90, 95, 99):
        big = Path(pwd.getpwnam(BOB).pw_dir) / A1 / "data.bin"  # a large (allowed) file makes the copy slow
        _as_user(BOB, "dd", "if=/dev/urandom", f"of={big}", "bs=1M", f"count={size_mb}", "status=none")
        def post_submit():
            try:
                bob.api.post(f"{bob.server}/assignments/submit", data={"course_id": COURSE_ID, "assignment_id": A1},
                             timeout=300)
            except Exception:  # noqa: BLE001 - the server dies under it: expected
                pass

        submit = threading.Thread(target=post_submit)
        pid = _server_pid(BOB)
        submit.start()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(p.name.startswith(f".partial-{BOB}+") for p in inbound.iterdir()):
            time.sleep(0.002)
        os.killpg(os.getpgid(pid), signal.SIGKILL)  # the server and everything in its session
        submit.join(timeout=300)
        partial = [p for p in inbound.iterdir() if p.name.startswith(f".partial-{BOB}+")]
        completed = submissions(BOB)[len(bob_before):]
        for entry in completed:  # a submission under its final name is always complete
            assert (entry / "timestamp.txt").is_file() and (entry / "data.bin").stat().st_size == size_mb << 20
        if partial and not completed:
            killed_mid_copy = True
            break
        bob.stop_server()
        bob.start_server()
    assert killed_mid_copy, "the server was never killed while it was writing the submission"
    print(f"[hub] {BOB}'s server killed mid-submit: {len(partial)} hidden partial folder, "
          f"{len(submissions(BOB))} complete submission(s)", flush=True)
    bob.stop_server()  # the hub notices the dead server; a fresh one for the feedback later
    bob.start_server()

    # -- 4. the instructor grades: collect, feedback and release_feedback as their own unix user; autograde
    # as root, as the grading README says (the sandboxed kernels then get unprivileged uids of their own;
    # as a plain user, grade autograde's merge currently fails writing its read-only copies), then the
    # course is given back to the instructor --
    grade = ("butterfly-edu", "grade", "--course", str(course))
    owner = pwd.getpwnam(INSTRUCTOR)
    for label, user, command in (
            ("collect", INSTRUCTOR, (*grade, "collect", A1, "--exchange", str(EXCHANGE))),
            ("autograde", "root", (*grade, "autograde", A1, "--jobs", "2", "--no-progress")),
            ("feedback", INSTRUCTOR, (*grade, "feedback", A1)),
            ("release_feedback", INSTRUCTOR, ("nbgrader", "release_feedback", A1))):
        started = time.monotonic()
        if user == "root":
            env = {"HOME": "/root", "PATH": f"{PREFIX / 'venv' / 'bin'}:/usr/bin:/bin", "LANG": "C.UTF-8"}
            done = subprocess.run(list(command), capture_output=True, text=True, cwd=str(course), env=env)
            subprocess.run(["chown", "-R", f"{owner.pw_uid}:{owner.pw_gid}", str(course)], check=True)
        else:
            done = _as_user(user, *command, cwd=str(course))
        _timed(f"instructor: {label}", started)
        if done.returncode != 0:
            SCREENSHOTS.mkdir(parents=True, exist_ok=True)
            (SCREENSHOTS / f"{label}.log").write_text(done.stdout + "\n" + done.stderr)
        assert done.returncode == 0, (label, done.stdout[-3000:], done.stderr[-3000:])

    # one graded submission per student, the later one, the right scores
    from nbgrader.api import Gradebook

    with Gradebook(f"sqlite:///{course / 'gradebook.db'}", course_id=COURSE_ID) as gradebook:
        graded = {s.student.id: (s.score, s.max_score, s.timestamp) for s in gradebook.assignment_submissions(A1)}
    assert sorted(graded) == sorted(STUDENTS)
    assert {s: graded[s][0] for s in STUDENTS} == {ADA: 10, BOB: 10, CYD: 9}, graded
    assert all(graded[s][1] == 10 for s in STUDENTS)
    assert (course / "submitted" / ADA / A1 / "timestamp.txt").read_text().strip() == ada_latest
    assert not (course / "submitted" / BOB / A1 / "timestamp.txt").read_text().startswith("2099"), "forgery graded"

    # -- 5. each student fetches their own feedback --
    cyd = User(url, CYD, passwords[CYD])
    for person, score in ((ada, "10"), (bob, "10"), (cyd, "9")):
        person.nbgrader("fetch_feedback")
        reports = list((Path(pwd.getpwnam(person.name).pw_dir) / A1 / "feedback").glob(f"*/{NAME}.html"))
        assert len(reports) >= 1, person.name
        newest = max(reports, key=lambda p: p.stat().st_mtime).read_text()
        assert re.search(rf"Score:\s*{score}(\.0)?\s*/\s*10", newest), (person.name, re.findall(r"Score:[^<]*", newest))

    # -- nobody reads what is not theirs (real file-system access as each user, with positive controls) --
    gradebook_file = course / "gradebook.db"
    for student in STUDENTS:
        own = submissions(student)[-1] / f"{NAME}.ipynb"
        assert _can_read(student, own), f"{student} cannot read their own submission"
        assert _can_read(INSTRUCTOR, own), f"the instructor cannot read {student}'s submission"
        assert not _can_list(student, inbound), f"{student} can list the inbound folder"
        assert not _can_list(student, EXCHANGE / COURSE_ID / "feedback")
        assert not _can_read(student, gradebook_file), f"{student} can read the gradebook"
        assert not _can_list(student, course.parent), f"{student} can list the instructor's course"
        assert not _can_read(student, course / "source" / A1 / f"{NAME}.ipynb"), f"{student} can read the master"
        for other in STUDENTS:
            if other != student:
                theirs = submissions(other)[-1] / f"{NAME}.ipynb"
                assert not _can_read(student, theirs), f"{student} can read {other}'s submission"
                assert not _can_read(student, Path(pwd.getpwnam(other).pw_dir) / A1 / f"{NAME}.ipynb")
    assert _can_read(INSTRUCTOR, gradebook_file)

    # -- nbgitpuller: the lectures arrive, a student's edit survives the next pull --
    pull_api = f"{ada.server}/git-pull/api"
    query = {"repo": str(PREFIX / "material" / f"{COURSE_ID}.git"), "branch": "main", "targetpath": COURSE_ID}

    def pull(person):
        started = time.monotonic()
        with person.api.get(pull_api.replace(ADA, person.name), params=query, stream=True, timeout=300) as stream:
            events = "".join(chunk.decode() for chunk in stream.iter_content(None))
        _timed(f"{person.name}: nbgitpuller pull", started)
        assert '"phase": "finished"' in events and '"phase": "error"' not in events, events[-2000:]

    pull(ada)
    lectures = Path(pwd.getpwnam(ADA).pw_dir) / COURSE_ID / "lectures"
    first = sorted(p for p in lectures.glob("[0-9][0-9]_*") if p.suffix in (".md", ".ipynb"))[0]
    contents = f"{ada.server}/api/contents/{COURSE_ID}/lectures/{first.name}"
    text = ada.api.get(contents, params={"type": "file", "format": "text"}, timeout=60).json()["content"]
    reply = ada.api.put(contents, json={"type": "file", "format": "text", "content": "ada's own note\n" + text},
                        timeout=60)  # what saving in the editor does
    assert reply.status_code == 200, reply.text[:500]
    # the course publishes a change to that same notebook and a new file
    work = Path(f"/tmp/bfehub-material-{os.getpid()}")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@localhost"]
    subprocess.run([*git, "clone", "--quiet", query["repo"], str(work)], check=True)
    upstream = (work / "lectures" / first.name).read_text()
    (work / "lectures" / first.name).write_text(upstream.replace("\n", "\nan upstream correction\n", 1))
    (work / "lectures" / "NEWS.md").write_text("new material\n")
    subprocess.run([*git, "-C", str(work), "commit", "--quiet", "-am", "x"], check=True)
    subprocess.run([*git, "-C", str(work), "add", "lectures/NEWS.md"], check=True)
    subprocess.run([*git, "-C", str(work), "commit", "--quiet", "-m", "news"], check=True)
    subprocess.run([*git, "-C", str(work), "push", "--quiet", "origin", "main"], check=True)
    shutil.rmtree(work)
    subprocess.run(["chmod", "-R", "a+rX", str(PREFIX / "material")], check=True)
    pull(ada)
    assert (lectures / "NEWS.md").is_file(), "the new material did not arrive"
    assert "ada's own note" in (lectures / first.name).read_text(), "nbgitpuller overwrote the student's edit"

    # -- the end: stopping the set-up command stops the hub, the proxy and every user's server --
    assert _processes_of(STUDENTS), "no student process was running before the stop (the check below would be empty)"
    ports = (settings["port"], settings["hub_port"], settings["proxy_api_port"])
    assert all(_port_open(port) for port in ports)
    process = hub["process"]
    started = time.monotonic()
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=120) == 0, "".join(hub["lines"])[-3000:]
    deadline = time.monotonic() + 30
    while _processes_of((INSTRUCTOR, *STUDENTS)) and time.monotonic() < deadline:
        time.sleep(0.5)
    _timed("hub stop (hub, proxy and all servers)", started)
    assert not _processes_of((INSTRUCTOR, *STUDENTS)), _processes_of((INSTRUCTOR, *STUDENTS))
    assert not any(_port_open(port) for port in ports)
    text = "".join(hub["lines"])
    assert "idle-culler" in text and not re.search(r"idle.culler.*(403|Traceback)", text), "the culler failed"
    print("[hub timing] " + ", ".join(f"{k}: {v:.1f} s" for k, v in TIMINGS.items()), flush=True)


def test_setup_hub_names_a_bad_roster(tmp_path):
    """The set-up command's roster errors: one line naming the file and line, exit code 1, no traceback."""
    cases = {
        "username,email\nada,x\n": "line 1: the header must be 'username,role'",
        "username,role\nada,teacher\n": "line 2: role 'teacher' is neither instructor nor student",
        "username,role\nada,instructor\nAda Lovelace,student\n": "line 3: username 'Ada Lovelace' is not",
        "username,role\nada,instructor\nada,student\n": "line 3: ada is listed twice",
        "username,role\nada,student\n": "no instructor",
        "username,role\nada,instructor,extra\n": "line 2: 3 fields, expected 2",
    }
    for text, message in cases.items():
        roster = tmp_path / "roster.csv"
        roster.write_text(text)
        done = subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv[1]); import setup_hub; "
                               "setup_hub.read_roster(sys.argv[2])", str(SETUP.parent), str(roster)],
                              capture_output=True, text=True)
        assert done.returncode != 0 and message in done.stderr, (text, done.stderr[-500:])
        if os.geteuid() == 0:  # the real command: a one-line error, exit 1, before it changes anything
            done = subprocess.run([sys.executable, str(SETUP), str(roster), "--prefix", str(tmp_path / "p"),
                                   "--no-start"], capture_output=True, text=True)
            assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
            assert done.stderr.count("\n") == 1 and message in done.stderr, done.stderr
            assert not (tmp_path / "p").exists()
    (tmp_path / "roster.csv").write_bytes(b"username,role\n\xff\n")
    done = subprocess.run([sys.executable, str(SETUP), str(tmp_path / "roster.csv"), "--no-start"],
                          capture_output=True, text=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    expected = "not UTF-8" if os.geteuid() == 0 else "run as root"
    assert expected in done.stderr, done.stderr


def test_kubernetes_values_match_the_one_machine_hub():
    """Not a cluster run (there is none here): the values are YAML whose settings are the one-machine ones."""
    yaml = pytest.importorskip("yaml")
    here = ROOT / "deploy" / "jupyterhub"
    values = yaml.safe_load((here / "kubernetes" / "values.yaml").read_text())
    single = values["singleuser"]
    assert single["cmd"] == "jupyterhub-singleuser" and single["defaultUrl"] == "/lab"
    assert single["memory"]["limit"] and single["cpu"]["limit"]
    mounts = {m["name"]: m["mountPath"] for m in single["storage"]["extraVolumeMounts"]}
    volumes = {v["name"] for v in single["storage"]["extraVolumes"]}
    assert mounts == {"nbgrader-exchange": "/srv/nbgrader/exchange"} and volumes == set(mounts)
    assert values["cull"]["enabled"] is True and values["cull"]["timeout"] > 0
    # the instructor role is the one the one-machine hub loads
    config = (here / "jupyterhub_config.py").read_text()
    scopes = re.search(r'"name": "instructor", "groups": \["instructors"\],\s*"scopes": (\[[^\]]*\])', config).group(1)
    assert values["hub"]["loadRoles"]["instructor"]["scopes"] == json.loads(scopes)
    assert values["hub"]["loadRoles"]["instructor"]["groups"] == ["instructors"]
    for name, code in values["hub"]["extraConfig"].items():
        compile(code, name, "exec")  # the hub would execute it
    assert "/opt/butterfly-edu/instructor-config" in values["hub"]["extraConfig"]["20-course-identity"]
    dockerfile = (here / "Dockerfile").read_text()
    assert "build-env.sh /src /opt/butterfly-edu /srv/nbgrader/exchange" in dockerfile  # the tested build step
    assert 'CMD ["jupyterhub-singleuser"]' in dockerfile
