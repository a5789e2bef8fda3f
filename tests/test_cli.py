import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "vatutor.cli", *args], capture_output=True, text=True)


def test_help_lists_every_command():
    out = run("--help")
    assert out.returncode == 0
    for word in ("start", "lectures", "grade", "release"):
        assert word in out.stdout


def test_start_finds_the_lectures_folder():
    from vatutor.cli import lectures_dir
    assert (lectures_dir() / "03_body_models_and_lbs.ipynb").exists()


def test_unknown_command_is_an_error():
    out = run("teach")
    assert out.returncode == 2 and "invalid choice" in out.stderr


def test_grade_help_lists_the_instructor_options():
    out = run("grade", "--help")
    assert out.returncode == 0
    for flag in ("--lecture", "--roster", "--format", "--feedback-dir", "--all-or-nothing",
                 "--due", "--update", "--released", "--layout"):
        assert flag in out.stdout
