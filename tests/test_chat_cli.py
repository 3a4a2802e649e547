"""The terminal chat and the memory commands as a user runs them: subprocesses, piped input, real weights."""

import io
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import SOTA, generated_path, sota_path

FASTVG = [sys.executable, "-m", "fastvg"]
pytestmark = pytest.mark.usefixtures("plumbing_env")  # the subprocesses run the colour-histogram encoder


def run(args, stdin="", check=True):
    env = {**os.environ, "FASTVG_PROGRESS": "0"}
    out = subprocess.run(FASTVG + args, input=stdin, capture_output=True, text=True, env=env, timeout=600)
    assert "Traceback" not in out.stderr, out.stderr
    if check:
        assert out.returncode == 0, out.stderr
    return out


def replies(stdout):
    return [line[3:] for line in stdout.splitlines() if line.startswith("S> ")]


def test_done_when_example(tmp_path):
    """The issue's own check: one piped line shows an image, the next teaches it (a generated picture)."""
    out = run(
        ["chat", "--camera", "sim", "--memory", str(tmp_path / "m")],
        f"/show {generated_path('apple', 0)}\nthis is an apple\n",
    )
    assert out.stdout == "S> Please, show me more examples of apple.\n"


def test_scripted_session_restart_and_memory_commands(sota, tmp_path, monkeypatch):
    monkeypatch.delenv("FASTVG_ENCODER")  # the tiers of a recognition are asserted: the real encoder
    mem = str(tmp_path / "m")
    lines = []
    for lbl in ("apple", "banana"):
        for i in range(5):
            lines += [f"/show {sota_path(lbl, i)}", f"this is {'an' if lbl == 'apple' else 'a'} {lbl}"]
    lines += [f"/show {sota_path('banana', 15)}", "what's this?", "yes", "what do you know?", "exit", "never read"]
    out = run(["chat", "--camera", "sim", "--memory", mem], "\n".join(lines) + "\n")
    got = replies(out.stdout)
    assert got[:10] == (
        ["Please, show me more examples of apple."] * 4
        + ["I am learning apple."]
        + ["Please, show me more examples of banana."] * 4
        + ["I am learning banana."]
    )
    # two labels: too few to calibrate, so the memory's prior asks (a "yes" then stores the frame)
    assert got[10] in (
        "This is a banana. Am I right?",
        "I think this is a banana. Am I right?",
        "I am not sure. Is this a banana?",
    )
    assert got[11] in ("Great!", "I am updating my systems on banana.")
    assert got[12] == "I know: apple (5 examples), banana (6 examples)."
    assert got[13] == "Goodbye!" and len(got) == 14

    listed = json.loads(run(["memory", "list", "--json", "--memory", mem]).stdout)
    assert listed == {"labels": {"apple": 5, "banana": 6}}
    assert run(["memory", "check", "--memory", mem]).stdout.startswith("OK: 11 examples of 2 labels")

    # a new process finds everything it learned
    out = run(["chat", "--camera", f"image:{sota_path('apple', 17)}", "--memory", mem], "what is this\n")
    assert replies(out.stdout)[0] in (
        "This is an apple. Am I right?",
        "I think this is an apple. Am I right?",
        "I am not sure. Is this an apple?",
    )

    run(["memory", "rename", "banana", "yellow fruit", "--memory", mem])
    run(["memory", "forget", "apple", "--memory", mem])
    assert json.loads(run(["memory", "list", "--json", "--memory", mem]).stdout) == {"labels": {"yellow_fruit": 6}}
    run(["memory", "export", str(tmp_path / "export"), "--memory", mem])
    assert len(list((tmp_path / "export" / "yellow_fruit").glob("*.png"))) == 6


def test_import_per_label_and_dir_camera(sota, tmp_path):
    mem = str(tmp_path / "m")
    out = run(["memory", "import", str(SOTA), "--per-label", "5", "--memory", mem])
    assert "Imported 100 examples" in out.stdout
    listed = json.loads(run(["memory", "list", "--json", "--memory", mem]).stdout)["labels"]
    assert len(listed) == 20 and set(listed.values()) == {5}
    # replay a folder as the camera: each question reads the next image
    out = run(["chat", "--camera", f"dir:{SOTA / 'laptop'}", "--memory", mem], "what is this\nno\n" * 3)
    got = replies(out.stdout)
    assert len(got) == 6 and got[1] == "What is this, then?"
    assert all("laptop" in g for g in got[0::2]), got  # frames 0-2 were taught, so they come back as laptop


def test_user_errors_are_messages_not_tracebacks(sota, tmp_path):
    mem = str(tmp_path / "m")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    noimg = tmp_path / "notes.png"
    noimg.write_text("just some text")
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    script = (
        "\n".join(
            [
                "this is an apple",  # nothing shown yet
                f"/show {bad}",
                f"/show {noimg}",
                f"/show {empty}",
                f"/show {tmp_path / 'missing.png'}",
                f"/show {sota_path('apple', 0)}",
                "this is a " + "x" * 10_000,
                "this is ../x",
                "this is an apple",
            ]
        )
        + "\n"
    )
    out = run(["chat", "--camera", "sim", "--memory", mem], script)
    got = replies(out.stdout)
    assert got[0] == "I can't see anything. Show me the object first."
    assert all(g.startswith("I can't show that:") for g in got[1:5])
    assert "limit" in got[5] and "slash" in got[6]
    assert got[7] == "Please, show me more examples of apple."
    assert run(["memory", "check", "--memory", mem]).returncode == 0

    out = run(["chat", "--camera", "0", "--memory", mem], "", check=False)
    assert out.returncode == 2 and "--camera dir:PATH" in out.stderr
    assert len(out.stderr.splitlines()) == 1, out.stderr  # OpenCV's own warnings stay quiet
    out = run(["memory", "import", str(tmp_path / "nowhere"), "--memory", mem], check=False)
    assert out.returncode == 2 and "No such folder" in out.stderr


def test_second_chat_on_same_memory_is_refused(sota, tmp_path):
    mem = str(tmp_path / "m")
    env = {**os.environ, "FASTVG_PROGRESS": "0"}
    first = subprocess.Popen(
        FASTVG + ["chat", "--camera", "sim", "--memory", mem],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        first.stdin.write("help\n")
        first.stdin.flush()
        assert first.stdout.readline().startswith("S> You can say")  # the first one is up and holds the memory
        out = run(["chat", "--camera", "sim", "--memory", mem], "help\n", check=False)
        assert out.returncode == 2 and "in use by process" in out.stderr
    finally:
        first.kill()
        first.wait()


def test_sigkill_while_learning_loses_nothing_replied(sota, tmp_path):
    """Kill the chat mid-session; every example whose reply was printed is in the store, and check passes."""
    mem = str(tmp_path / "m")
    env = {**os.environ, "FASTVG_PROGRESS": "0"}
    total_replied = 0
    for round_, kill_after in enumerate((3, 7)):
        proc = subprocess.Popen(
            FASTVG + ["chat", "--camera", "sim", "--memory", mem],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        seen = 0
        for i in range(20):
            lbl = ("apple", "banana")[i % 2]
            proc.stdin.write(f"/show {sota_path(lbl, (i + round_ * 7) % 20)}\nthis is a {lbl}\n")
            proc.stdin.flush()
            if proc.stdout.readline().startswith("S> "):
                seen += 1
            if seen == kill_after:
                # more lines are in flight: the kill lands while the next example is being written
                proc.stdin.write(f"/show {sota_path('cup', i)}\nthis is a cup\n")
                proc.stdin.flush()
                time.sleep(0.05 * round_)
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait()
        total_replied += seen
        assert run(["memory", "check", "--memory", mem]).returncode == 0
        stored = sum(json.loads(run(["memory", "list", "--json", "--memory", mem]).stdout)["labels"].values())
        assert stored >= total_replied
        assert stored <= total_replied + round_ + 1  # at most the in-flight examples on top


def test_help_lists_the_terminal_commands_too(tmp_path):
    """The dialogue's help, then the chat's own /commands (no data needed)."""
    out = run(["chat", "--camera", "sim", "--memory", str(tmp_path / "m")], "help\n")
    lines = out.stdout.splitlines()
    assert lines[0].startswith("S> You can say") and "/show PATH" in lines[1] and "/quit" in lines[1]
    out = run(["chat", "--camera", "sim", "--memory", str(tmp_path / "m")], "/nonsense\n")
    assert "/show PATH" in out.stdout


def test_a_bug_fails_one_turn_and_one_command_without_a_traceback(tmp_path, monkeypatch, capsys):
    """An unexpected exception (a bug) inside a chat turn is one line and the chat goes on; a command that
    fails the same way prints one line with how to see the details (-v), exit status 1."""
    from fastvg.agent import Agent
    from fastvg.cli import main

    def broken(self, *args, **kwargs):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(Agent, "respond", broken)
    monkeypatch.setattr("sys.stdin", io.StringIO("what is this?\nquit\n"))
    assert main(["chat", "--camera", "sim", "--memory", str(tmp_path / "m")]) == 0
    out = capsys.readouterr()
    said = replies(out.out)
    assert said[0].startswith("Sorry, that went wrong inside fastvg (RuntimeError)") and "fastvg -v chat" in said[0]
    assert "Traceback" not in out.err + out.out

    monkeypatch.setattr("fastvg.interfaces.memory_commands.memory_dir_state", broken)
    assert main(["memory", "list", "--memory", str(tmp_path / "m")]) == 1
    err = capsys.readouterr().err
    assert "internal error (RuntimeError: simulated bug)" in err and "Traceback" not in err
