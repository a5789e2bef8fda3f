"""The ``vatutor`` command.

    vatutor start [--dir D] [--ip I] [--port P] [--token T] [--update] [--no-browser]
                                          JupyterLab on a working copy of the lectures
    vatutor site --out build/site         the course website (static HTML)
    vatutor lectures run [NAMES...]       execute lectures headless
    vatutor grade SUBMISSIONS... --out F  grade notebooks into a gradebook
    vatutor release SOURCE... --out DIR   write student notebooks
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
from pathlib import Path

# subcommand -> module that defines register(subparsers) and run(args)
SUBCOMMANDS = {
    "start": "vatutor.cli",
    "lectures": "vatutor.runner",
    "grade": "vatutor.grading.gradebook",
    "release": "vatutor.grading.release",
    "site": "vatutor.site",
}


def lectures_dir() -> Path:
    """The folder of lecture notebooks: ./lectures, else the checkout's, else the installed ones."""
    here = Path.cwd() / "lectures"
    if here.is_dir():
        return here
    from vatutor.course import shipped_lectures_dir
    return shipped_lectures_dir()


# ---------------------------------------------------------------- vatutor start

def register(subparsers) -> None:
    from vatutor.course import DEFAULT_FOLDER
    p = subparsers.add_parser(
        "start", help="open JupyterLab on your working copy of the lectures",
        description="Copy the course's lectures into a working folder (first start only; your "
                    "edited notebooks are never overwritten) and open JupyterLab there.")
    p.add_argument("--dir", type=Path, default=DEFAULT_FOLDER, metavar="DIR",
                   help=f"your working folder for the notebooks (default: ./{DEFAULT_FOLDER})")
    p.add_argument("--update", action="store_true",
                   help="add lectures that are new or changed in this vatutor; a changed lecture "
                        "you have edited is written beside your copy, never over it")
    p.add_argument("--ip", default=None, metavar="ADDRESS",
                   help="address to listen on (default: localhost; 0.0.0.0 for every interface)")
    p.add_argument("--port", type=int, default=None, metavar="P",
                   help="port to listen on (default: 8888 or the next free one); a given port "
                        "that is busy is an error")
    p.add_argument("--token", default=None, metavar="T",
                   help="the access token for the URL (default: a random one; '' disables it, "
                        "only on a trusted machine)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.set_defaults(run=run)


def lab_argv(args, folder: Path) -> list:
    """JupyterLab's command-line options for ``vatutor start``'s arguments."""
    argv = [f"--ServerApp.root_dir={folder}"]
    if args.ip is not None:
        argv.append(f"--ServerApp.ip={args.ip}")
    if args.port is not None:
        argv += [f"--ServerApp.port={args.port}", "--ServerApp.port_retries=0"]
    if args.token is not None:
        argv.append(f"--IdentityProvider.token={args.token}")
    if args.no_browser:
        argv.append("--no-browser")
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        argv.append("--allow-root")   # containers often run as root
    return argv


def lab_environment(args) -> dict:
    """Variables for the kernels: trame's 3D views reach the browser through the Jupyter server.

    With jupyter-server-proxy the views' iframes load from the server's own
    address and port (``/proxy/<port>/``), so they work for a remote browser
    too (``--ip 0.0.0.0``), not only on the machine that runs the kernel.
    """
    env = {}
    if importlib.util.find_spec("jupyter_server_proxy") is not None:
        env.setdefault("PYVISTA_TRAME_SERVER_PROXY_PREFIX", "/proxy/")
    return env


def run(args) -> int:
    from vatutor.course import prepare_course
    try:
        report = prepare_course(args.dir, update=args.update)
    except (FileNotFoundError, NotADirectoryError) as e:
        print(f"vatutor start: {e}", file=sys.stderr)
        return 2
    for line in report.lines():
        print(f"vatutor start: {line}")
    print(f"vatutor start: your notebooks are in {report.folder}")
    for key, value in lab_environment(args).items():
        os.environ.setdefault(key, value)
    from jupyterlab.labapp import main as lab_main
    lab_main(lab_argv(args, report.folder))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="vatutor", description="vatutor: run, grade and release the course notebooks.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module in SUBCOMMANDS.items():
        importlib.import_module(module).register(sub)
    args = parser.parse_args(argv)
    return int(args.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
