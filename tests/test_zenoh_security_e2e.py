"""Who gets in: the secure router of config/zenoh/ (TLS, user/password, access control), real processes.

Certificates are made at test time by config/zenoh/make-certs.sh in a temp copy of config/zenoh/ (the
processes run there, so the files' relative paths hold). The copy also gets what the shipped files must
not hold: the intruder (a user in users.txt with no rights) and a second vehicle, blimp2, whose users
(``gcs-blimp2``...) have the rights of blimp1's on blimp2's keys only (:func:`add_vehicle`, the way
docs/security.md tells a lab to add one). In-test sessions use the same credentials
with absolute paths. The access-control test checks every (user, key) pair against the policy of
docs/security.md; the stack test shows an authenticated user without rights cannot command the
vehicle while the legitimate operator can take the lock, arm and fly it (the real ``blimp web``, run as
user web, shows it can read the estimate; its operator commands are sent from the test with the same
credentials, as a browser click would be).
"""

from __future__ import annotations

import json
import logging
import math
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO_ROOT, Processes, blimp_command, free_tcp_port, free_udp_port, wait_for

from blimp import wire
from blimp.zenoh_session import load_config_file, session_config

pytestmark = pytest.mark.e2e
VEHICLE = "blimp1"  # the vehicle of the shipped access-control rules
OTHER = "blimp2"  # a second vehicle, added by the tests (add_vehicle)
OTHER_USERS = ("gcs", "bridge", "emulator", "web", "recorder")
READY_S = 60.0
PASSWORD = "{}-example-password"  # config/zenoh/users.txt
INTRUDER_MARK = b"intruder-test"
log = logging.getLogger(__name__)


def add_vehicle(access_control: dict[str, Any], template: str, vehicle: str) -> dict[str, Any]:
    """``access_control`` plus a copy of every ``<template>-`` rule, subject and policy for ``vehicle``: its
    key space in place of the template's, user ``U-<vehicle>`` in place of ``U``."""
    def retarget(item: dict[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in item.items() if v is not None}
        out["id"] = vehicle + out["id"].removeprefix(template)
        if "key_exprs" in out:
            out["key_exprs"] = [k.replace(f"blimp/{template}/", f"blimp/{vehicle}/") for k in out["key_exprs"]]
        for ref in ("rules", "subjects"):
            if ref in out:
                out[ref] = [vehicle + r.removeprefix(template) for r in out[ref]]
        if "usernames" in out:
            out["usernames"] = [f"{u}-{vehicle}" for u in out["usernames"]]
        return out

    acl = {k: v for k, v in access_control.items() if v is not None}
    for part in ("rules", "subjects", "policies"):
        mine = [item for item in acl[part] if item["id"].startswith(f"{template}-")]
        assert mine, f"no {template}- {part} to copy"
        acl[part] = [*acl[part], *(retarget(item) for item in mine)]
    return acl


class SecureSite:
    """A temp working directory holding config/zenoh/ with fresh certificates, and a running router."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.dir = root / "config" / "zenoh"
        shutil.copytree(REPO_ROOT / "config" / "zenoh", self.dir, ignore=shutil.ignore_patterns("certs"))
        # the test accounts live here, not in the shipped list: the intruder (no rights) and blimp2's users
        shipped_users = (self.dir / "users.txt").read_text()
        assert "intruder" not in shipped_users
        extra = ["intruder", *(f"{u}-{OTHER}" for u in OTHER_USERS)]
        (self.dir / "users.txt").write_text(shipped_users + "".join(f"{u}:{PASSWORD.format(u)}\n" for u in extra))
        shipped = load_config_file(self.dir / "router.json5")
        acl = add_vehicle(json.loads(shipped.get_json("access_control")), VEHICLE, OTHER)
        head, found, _ = (self.dir / "router.json5").read_text().partition("\n  access_control: {")
        assert found, "router.json5: no top-level access_control"
        (self.dir / "router.json5").write_text(f"{head}\n  access_control: {json.dumps(acl)},\n}}\n")
        derived = load_config_file(self.dir / "router.json5")
        for part in ("mode", "listen", "transport"):  # access_control ends the file: nothing else was cut
            assert derived.get_json(part) == shipped.get_json(part), part
        for where in ("config/zenoh/certs", "wrong-ca"):
            subprocess.run(["sh", str(self.dir / "make-certs.sh"), where], cwd=root, check=True,
                           capture_output=True, timeout=30)
        self.port = free_tcp_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"

    def client_config(self, user: str | None, password: str | None = None, ca: Path | None = None,
                      endpoint: str | None = None) -> Any:
        conf = session_config("client", [endpoint or self.endpoint])
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca or self.dir / "certs/ca.pem")))
        if user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password or PASSWORD.format(user)))
        return conf

    def open(self, user: str | None, password: str | None = None, ca: Path | None = None,
             endpoint: str | None = None) -> Any:
        import zenoh

        return zenoh.open(self.client_config(user, password, ca, endpoint))

    def args(self, user: str, mode_flag: str = "--mode", connect_flag: str = "--connect") -> list[str]:
        return ["--zenoh-config", f"config/zenoh/client-{user}.json5", mode_flag, "client", connect_flag, self.endpoint,
                "--vehicle-id", VEHICLE]


def _ready(processes: Processes, proc: Any, text: str, what: str) -> None:
    wait_for(lambda: text in processes.log_text(proc) or proc.poll() is not None, READY_S, f"{what} to be ready")
    assert proc.poll() is None, f"{what} exited:\n{processes.log_text(proc)[-3000:]}"


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureSite]:
    """One secure router for the module's tests (its start-up is most of a test's cost)."""
    root = tmp_path_factory.mktemp("secure")
    procs = Processes(root)
    try:
        s = SecureSite(root / "site")
        router = procs.start([*blimp_command(), "router", "--zenoh-config", "config/zenoh/router.json5",
                              "--listen", s.endpoint], name="router", cwd=s.root)
        _ready(procs, router, "router listening", "router")
        yield s
        assert Processes.stop(router, timeout_s=20.0) == 0, procs.log_text(router)[-3000:]
    finally:
        procs.kill_all()


def _open_error(site: SecureSite, **kw: Any) -> tuple[str, float]:
    t0 = time.monotonic()
    try:
        session = site.open(**kw)
    except Exception as exc:  # zenoh.ZError
        return f"{type(exc).__name__}: {exc}", time.monotonic() - t0
    session.close()
    return "", time.monotonic() - t0


def test_who_may_connect(site: SecureSite) -> None:
    t0 = time.monotonic()
    ok = site.open("gcs")
    t_ok = time.monotonic() - t0
    ok.close()
    refused = {
        "no credentials": _open_error(site, user=None),
        "wrong password": _open_error(site, user="gcs", password="guess"),
        "unknown user": _open_error(site, user="mallory", password="x"),
        "wrong CA": _open_error(site, user="gcs", ca=site.root / "wrong-ca" / "ca.pem"),
        "plain tcp": _open_error(site, user="gcs", endpoint=f"tcp/127.0.0.1:{site.port}"),
    }
    log.info(f"legitimate TLS + usrpwd open: {t_ok * 1e3:.0f} ms")
    for what, (err, dt) in refused.items():
        log.info(f"refused ({what}) in {dt * 1e3:.0f} ms: {err[:100]}")
    assert all(err for err, _ in refused.values()), refused
    assert all("Unable to connect" in err for err, _ in refused.values()), refused


# (user, key) pairs the policy of config/zenoh/router.json5 lets through; every other pair is denied.
KEYS = ("gcs/force_cmd", "gcs/vehicle_cmd", "gcs/status", "operator/targets", "operator/command",
        "sensor/imu", "sensor/vicon", "vehicle/status", "foxglove/pose", "other/thing")
ALLOWED = {
    "gcs": {"gcs/force_cmd", "gcs/vehicle_cmd", "gcs/status", "foxglove/pose"},
    "bridge": {"sensor/imu", "sensor/vicon", "vehicle/status"},
    "web": {"operator/targets", "operator/command"},
    "emulator": {"sensor/vicon"},
    "recorder": set(),
    "intruder": set(),
    # the second vehicle's users may do on blimp1's keys what the intruder may: nothing
    **{f"{u}-{OTHER}": set() for u in ("gcs", "bridge", "web", "recorder")},
}


def _add_unless_own(into: set[str], own: bytes) -> Any:
    return lambda sample: into.add(str(sample.key_expr)) if sample.payload.to_bytes() != own else None


def test_access_control_matrix(site: SecureSite) -> None:
    """Each user puts on every key, interleaved; the recorder (reads all) sees exactly the allowed pairs."""
    got: set[tuple[str, str]] = set()
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        user = sample.payload.to_bytes().decode()
        with lock:
            got.add((user, str(sample.key_expr).removeprefix(f"blimp/{VEHICLE}/")))

    monitor = site.open("recorder")
    sessions = {u: site.open(u) for u in ALLOWED}
    try:
        sub = monitor.declare_subscriber(wire.key(VEHICLE, "**"), on_sample)
        # a web dashboard's subscribers too, to check a reader gets only its part (its own puts are
        # delivered inside its session, not through the router: not counted)
        web_got: set[str] = set()
        web_subs = [sessions["web"].declare_subscriber(wire.key(VEHICLE, k), _add_unless_own(web_got, b"web"))
                    for k in KEYS]
        pubs = {(u, k): s.declare_publisher(wire.key(VEHICLE, k)) for u, s in sessions.items() for k in KEYS}
        expected = {(u, k) for u, keys in ALLOWED.items() for k in keys}
        deadline = time.monotonic() + 20.0
        rounds = 0
        while True:
            for (u, _k), pub in pubs.items():
                pub.put(u.encode())
            rounds += 1
            time.sleep(0.02)
            with lock:
                if expected <= got and rounds >= 20:
                    break
            assert time.monotonic() < deadline, f"allowed puts missing: {sorted(expected - got)}"
        time.sleep(0.3)  # the last round's samples in flight
        with lock:
            seen = set(got)
        log.info(f"{rounds} rounds of {len(pubs)} puts; delivered pairs: {len(seen)} of {len(pubs)}")
        assert seen == expected, f"denied but delivered: {sorted(seen - expected)}"
        # the dashboard reads gcs/* and vehicle/* (what someone may write there), not sensors or operator/*
        assert {k.removeprefix(f"blimp/{VEHICLE}/") for k in web_got} == {
            "gcs/force_cmd", "gcs/vehicle_cmd", "gcs/status", "vehicle/status"}, web_got
        # the intruder's and blimp2's readers receive nothing of blimp1 even though data flows; blimp2's
        # recorder does get blimp2's gcs, and blimp1's recorder does not (rights per vehicle, both ways)
        other_rec = f"recorder-{OTHER}"
        foreign: dict[str, list[str]] = {u: [] for u in ("intruder", other_rec, f"web-{OTHER}")}
        subs = [sessions[u].declare_subscriber(wire.key(VEHICLE, "**"),
                                               lambda s, into=into: into.append(str(s.key_expr)))
                for u, into in foreign.items()]
        other_got: list[str] = []
        monitor_other: list[str] = []
        subs.append(sessions[other_rec].declare_subscriber(wire.key(OTHER, "**"),
                                                           lambda s: other_got.append(str(s.key_expr))))
        subs.append(monitor.declare_subscriber(wire.key(OTHER, "**"), lambda s: monitor_other.append("x")))
        other_pub = sessions[f"gcs-{OTHER}"].declare_publisher(wire.key(OTHER, "gcs/status"))
        wait_for(lambda: other_pub.put(b"gcs-blimp2") or other_got, 10.0, "blimp2's gcs status at blimp2's recorder")
        for _ in range(20):
            pubs[("gcs", "gcs/status")].put(b"gcs")
            other_pub.put(b"gcs-blimp2")
            time.sleep(0.01)
        time.sleep(0.3)
        log.info(f"blimp2's recorder got {len(other_got)} of its own vehicle's samples; foreign readers of blimp1: "
                 f"{ {u: len(v) for u, v in foreign.items()} }; blimp1's recorder of blimp2: {len(monitor_other)}")
        assert foreign == {u: [] for u in foreign}, foreign
        assert monitor_other == []
        assert len(other_got) >= 20 and set(other_got) == {f"blimp/{OTHER}/gcs/status"}
        for s in [sub, *subs, *web_subs]:
            s.undeclare()
    finally:
        for s in [monitor, *sessions.values()]:
            s.close()


class Watch:
    """What the recorder user sees: latest message per type, whether anything marked by the intruder passed."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latest: dict[type, Any] = {}
        self.intruder_samples = 0
        self.armed_seen = False
        self.forces = 0
        self.lock_holders: set[str] = set()

    def on_sample(self, sample: Any) -> None:
        att = sample.attachment
        if att is not None and att.to_bytes() == INTRUDER_MARK:
            with self.lock:
                self.intruder_samples += 1
            return
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        with self.lock:
            self.latest[type(msg)] = msg
            if isinstance(msg, wire.VehicleStatus):
                self.armed_seen |= msg.armed
            elif isinstance(msg, wire.ForceCommand):
                self.forces += 1
            elif isinstance(msg, wire.SupervisorStatus):
                self.lock_holders.add(msg.lock_holder)

    def get(self, cls: type) -> Any:
        with self.lock:
            return self.latest.get(cls)


def test_intruder_cannot_command_the_vehicle_operator_can(site: SecureSite, processes: Processes,
                                                          tmp_path: Path) -> None:
    vehicle_port = free_udp_port()
    cwd = site.root
    emulator = processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{vehicle_port}",
                                "--seed", "3", *site.args("emulator", "--mode", "--connect")],
                               name="emulator", cwd=cwd)
    bridge = processes.start([*blimp_command(), "bridge", "--mavlink", f"udpin:127.0.0.1:{vehicle_port}",
                              *site.args("bridge")], name="bridge", cwd=cwd)
    gcs = processes.start([*blimp_command(), "gcs", *site.args("gcs")], name="gcs", cwd=cwd)
    log_path = tmp_path / "secure.mcap"
    recorder = processes.start([*blimp_command(), "log", "record", "--out", str(log_path), *site.args("recorder")],
                               name="recorder", cwd=cwd)
    web = processes.start([*blimp_command(), "web", "--port", str(free_tcp_port()), *site.args("web")], name="web",
                          cwd=cwd)
    for proc, text, what in ((bridge, "bridge ready", "bridge"), (gcs, "gcs ready", "gcs"),
                             (recorder, "recording", "recorder"), (web, "web ready", "web")):
        _ready(processes, proc, text, what)

    watcher = site.open("recorder")
    watch = Watch()
    sub = watcher.declare_subscriber(wire.key(VEHICLE, "**"), watch.on_sample)
    intruder = site.open("intruder")
    operator = site.open("web")
    try:
        wait_for(lambda: (watch.get(wire.VehicleStatus) is not None and watch.get(wire.VehicleStatus).link_ok
                          and watch.get(wire.StateEstimate) is not None and watch.get(wire.StateEstimate).healthy
                          and watch.get(wire.SupervisorStatus) is not None),
                 40.0, "vehicle link up, a healthy estimate and the supervisor's status through the secure router")
        est0 = watch.get(wire.StateEstimate)
        # the dashboard (user web) reads the estimate through the router too
        wait_for(lambda: re.search(r"messages [1-9]\d*, estimate age \d", processes.log_text(web)), 15.0,
                 "the web dashboard to receive estimates")

        # the intruder (authenticated, no rights) tries everything for 2 s
        def iput(topic: str, msg: Any) -> None:
            intruder.put(wire.key(VEHICLE, topic), wire.encode(msg), attachment=INTRUDER_MARK)

        t_end = time.monotonic() + 2.0
        attempts = 0
        while time.monotonic() < t_end:
            now = time.time_ns()
            iput(wire.OperatorCommand.TOPIC, wire.OperatorCommand(now, "intruder", "take_lock", ""))
            iput(wire.OperatorCommand.TOPIC, wire.OperatorCommand(now, "intruder", "arm", ""))
            iput(wire.OperatorTargets.TOPIC, wire.OperatorTargets(now, "intruder", "replace", ((5.0, 5.0, -3.0),),
                                                                  (math.nan,)))
            iput(wire.VehicleCommand.TOPIC, wire.VehicleCommand(now, "arm", "intruder"))
            iput(wire.ForceCommand.TOPIC, wire.ForceCommand(now, (8.0, 0.0, -8.0), "intruder", True))
            attempts += 5
            time.sleep(0.05)
        time.sleep(0.5)
        status = watch.get(wire.SupervisorStatus)
        vstatus = watch.get(wire.VehicleStatus)
        est1 = watch.get(wire.StateEstimate)
        moved_m = math.dist(est0.position_ned_m, est1.position_ned_m)
        log.info(f"intruder: {attempts} puts in 2 s; delivered {watch.intruder_samples}; lock holders seen "
                 f"{sorted(watch.lock_holders)}; vehicle armed {vstatus.armed}; supervisor {status.state}; "
                 f"moved {moved_m:.3f} m; force commands seen {watch.forces}")
        assert watch.intruder_samples == 0
        assert "intruder" not in watch.lock_holders
        assert not watch.armed_seen and status.state != "armed"
        assert watch.forces == 0  # the gcs never flew (it only publishes force commands when armed)
        assert moved_m < 0.1

        # the operator (user "web") takes the lock and arms; the gcs's force commands reach the vehicle
        t_op = time.monotonic()
        cmd_pub = operator.declare_publisher(wire.key(VEHICLE, wire.OperatorCommand.TOPIC))
        tgt_pub = operator.declare_publisher(wire.key(VEHICLE, wire.OperatorTargets.TOPIC))

        def command(action: str) -> bool:
            """Send (again; the operator repeats until the station answers); False, for use in ``or``."""
            cmd_pub.put(wire.encode(wire.OperatorCommand(time.time_ns(), "operator", action, "")))
            return False

        wait_for(lambda: command("take_lock") or watch.get(wire.SupervisorStatus).lock_holder == "operator", 10.0,
                 "the operator's control lock", poll_s=0.5)
        t_lock = time.monotonic() - t_op
        wait_for(lambda: command("arm") or (watch.get(wire.SupervisorStatus).state == "armed"
                                            and watch.get(wire.VehicleStatus).armed), 20.0,
                 f"armed (supervisor: {watch.get(wire.SupervisorStatus).reason})", poll_s=1.0)
        t_armed = time.monotonic() - t_op
        tgt_pub.put(wire.encode(wire.OperatorTargets(time.time_ns(), "operator", "replace", ((0.0, 0.0, -1.5),),
                                                     (math.nan,))))
        wait_for(lambda: -watch.get(wire.StateEstimate).position_ned_m[2] > 0.5, 40.0,
                 "the vehicle to climb above 0.5 m on the gcs's force commands", poll_s=0.1)
        t_climb = time.monotonic() - t_op
        log.info(f"operator: lock after {t_lock:.1f} s, armed after {t_armed:.1f} s, above 0.5 m after "
                 f"{t_climb:.1f} s; force commands seen {watch.forces}")
        assert watch.forces > 5
        command("disarm")
        wait_for(lambda: not watch.get(wire.VehicleStatus).armed, 10.0, "disarmed")
        assert watch.intruder_samples == 0
    finally:
        sub.undeclare()
        for s in (watcher, intruder, operator):
            s.close()
    for proc in (web, gcs, bridge, emulator, recorder):
        assert Processes.stop(proc, timeout_s=20.0) == 0, processes.log_text(proc)[-3000:]
    assert log_path.stat().st_size > 0


def _openssl_cert(where: Path, name: str, ca: str = "ca") -> None:
    """An ECDSA key and a certificate with CN=name signed by ``ca`` (made first with ``name == ca``)."""
    key, pem = where / f"{name}.key", where / f"{name}.pem"
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-subj", f"/CN={name}"]
    if name == ca:
        subprocess.run(["openssl", "req", "-x509", *ec, "-days", "2", "-keyout", key, "-out", pem], check=True,
                       capture_output=True, timeout=30)
        return
    ext = where / f"{name}.ext"
    ext.write_text("subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n")
    subprocess.run(["openssl", "req", *ec, "-keyout", key, "-out", where / f"{name}.csr"], check=True,
                   capture_output=True, timeout=30)
    subprocess.run(["openssl", "x509", "-req", "-in", where / f"{name}.csr", "-CA", where / f"{ca}.pem", "-CAkey",
                    where / f"{ca}.key", "-CAcreateserial", "-days", "2", "-extfile", ext, "-out", pem], check=True,
                   capture_output=True, timeout=30)


def test_certificate_authentication_mtls_common_names(tmp_path: Path) -> None:
    """The alternative to usrpwd: mTLS, ACL subjects by certificate common name (in-process router)."""
    import zenoh

    for name in ("ca", "router", "gcs", "intruder"):
        _openssl_cert(tmp_path, name)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    tls = {"root_ca_certificate": str(tmp_path / "ca.pem"), "enable_mtls": True}
    acl = {"enabled": True, "default_permission": "deny", "rules": [
        {"id": "learn", "messages": ["declare_subscriber"], "flows": ["egress"], "permission": "allow",
         "key_exprs": ["blimp/**"]},
        {"id": "put-gcs", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": ["blimp/*/gcs/*"]},
        {"id": "sub", "messages": ["declare_subscriber"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": ["blimp/**"]},
        {"id": "recv", "messages": ["put"], "flows": ["egress"], "permission": "allow", "key_exprs": ["blimp/**"]}],
        "subjects": [{"id": "gcs", "cert_common_names": ["gcs"]},
                     {"id": "intruder", "cert_common_names": ["intruder"]}],
        "policies": [{"rules": ["put-gcs"], "subjects": ["gcs"]},
                     {"rules": ["learn", "sub", "recv"], "subjects": ["gcs", "intruder"]}]}
    rconf = session_config("router", listen=[endpoint])
    rconf.insert_json5("transport/link/tls", json.dumps({**tls, "listen_private_key": str(tmp_path / "router.key"),
                                                         "listen_certificate": str(tmp_path / "router.pem")}))
    rconf.insert_json5("access_control", json.dumps(acl))
    router = zenoh.open(rconf)

    def client(name: str | None) -> Any:
        conf = session_config("client", [endpoint])
        extra = {} if name is None else {"connect_private_key": str(tmp_path / f"{name}.key"),
                                         "connect_certificate": str(tmp_path / f"{name}.pem")}
        conf.insert_json5("transport/link/tls", json.dumps({**tls, **extra}))
        return zenoh.open(conf)

    sessions: list[Any] = [router]
    try:
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            client(None)  # TLS without a client certificate
        gcs, intruder, monitor = client("gcs"), client("intruder"), client("intruder")
        sessions += [gcs, intruder, monitor]
        got: list[bytes] = []
        monitor.declare_subscriber(wire.key(VEHICLE, "**"), lambda s: got.append(s.payload.to_bytes()))
        pubs = [s.declare_publisher(wire.key(VEHICLE, wire.ForceCommand.TOPIC)) for s in (gcs, intruder)]
        wait_for(lambda: [p.put(who) for p, who in zip(pubs, (b"gcs", b"intruder"), strict=True)] and b"gcs" in got,
                 10.0, "the gcs certificate's puts")
        for _ in range(20):
            for p, who in zip(pubs, (b"gcs", b"intruder"), strict=True):
                p.put(who)
            time.sleep(0.01)
        time.sleep(0.3)
        assert got.count(b"gcs") >= 20 and b"intruder" not in got
    finally:
        for s in reversed(sessions):
            s.close()


def test_demo_runs_the_whole_stack_on_the_secured_router(site: SecureSite, processes: Processes,
                                                          tmp_path: Path) -> None:
    """`blimp demo --zenoh-config-dir`: every process with its own credentials, TLS only, the ACL in force.

    The demo starts its own router (the site's files, a free TLS port) and flies the headless mission
    as user web; the recorder, as user recorder, logs every topic. A directory without the files is
    refused up front, naming the one missing.
    """
    out = tmp_path / "demo"
    demo = processes.start([*blimp_command(), "demo", "--headless", "--zenoh-config-dir", "config/zenoh",
                            "--log-dir", str(out)], name="demo", cwd=site.root)
    wait_for(lambda: demo.poll() is not None, 240, "the secured demo to finish")
    text = processes.log_text(demo)
    assert demo.returncode == 0, text[-4000:]
    assert "mission 'two_targets' complete" in text
    assert re.search(r"listening on tls/127\.0\.0\.1:\d+", (out / "router.log").read_text()), "router not on TLS"
    info = subprocess.run([*blimp_command(), "log", "info", str(out / "flight.mcap")], capture_output=True,
                          text=True, timeout=60, check=True).stdout
    for topic in ("gcs/force_cmd", "operator/targets", "sensor/vicon", "vehicle/status"):
        assert f"blimp/blimp1/{topic}" in info, info

    bad = subprocess.run([*blimp_command(), "demo", "--headless", "--zenoh-config-dir", str(tmp_path / "none"),
                          "--log-dir", str(tmp_path / "bad")], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no router.json5 for the router process" in bad.stderr, bad.stderr
