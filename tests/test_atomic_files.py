"""Output files (logs/atomic_files, issue 37): a replaced file keeps its permissions, a
symbolic link is written through, a device or a pipe is written in place, the check before a
run creates nothing, and no output lands inside an input folder."""

import os
import socket
import stat
import threading
from pathlib import Path

import pytest

from drake_inhand.logs.atomic_files import (
    atomic_output,
    check_output_paths,
    is_stream,
    write_text_atomically,
)


def one_line(error: pytest.ExceptionInfo, *expected: str) -> str:
    """The message of ``error``: one line, naming each of ``expected``."""
    message = str(error.value)
    assert "\n" not in message, message
    for text in expected:
        assert text in message, (text, message)
    return message


# --- Permissions and symbolic links -------------------------------------------------------------


def test_a_replaced_file_keeps_its_permissions(tmp_path):
    summary = tmp_path / "s.json"
    summary.write_text("earlier")
    summary.chmod(0o600)
    write_text_atomically(summary, "new")
    assert summary.read_text() == "new"
    assert stat.S_IMODE(summary.stat().st_mode) == 0o600


def test_a_new_file_gets_the_mode_of_any_new_file(tmp_path):
    mask = os.umask(0o022)
    try:
        write_text_atomically(tmp_path / "s.json", "new")
    finally:
        os.umask(mask)
    assert stat.S_IMODE((tmp_path / "s.json").stat().st_mode) == 0o644


def test_a_symbolic_link_is_written_through_and_stays_a_link(tmp_path):
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "summary.json"
    target.write_text("earlier")
    target.chmod(0o600)
    link = tmp_path / "link.json"
    link.symlink_to(Path("real") / "summary.json")  # relative, as `ln -s` makes it
    check_output_paths({"--summary": link}, {})
    write_text_atomically(link, "new")
    assert link.is_symlink() and os.readlink(link) == os.path.join("real", "summary.json")
    assert target.read_text() == "new" and stat.S_IMODE(target.stat().st_mode) == 0o600
    assert sorted(path.name for path in tmp_path.rglob("*")) == ["link.json", "real",
                                                                 "summary.json"]


def test_a_dangling_link_creates_its_target_and_its_folder(tmp_path):
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "new" / "dir" / "s.json")
    check_output_paths({"--summary": link}, {})
    assert sorted(tmp_path.iterdir()) == [link]  # the check creates nothing
    write_text_atomically(link, "new")
    assert link.is_symlink() and (tmp_path / "new" / "dir" / "s.json").read_text() == "new"


def test_a_dangling_link_whose_folder_cannot_be_created_fails_the_check(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "file" / "s.json")
    with pytest.raises(ValueError) as error:
        check_output_paths({"--summary": link}, {})
    one_line(error, f"--summary {link}", "cannot create its folder", "is not a folder")


def test_a_loop_of_links_fails_the_check_in_one_line(tmp_path):
    loop = tmp_path / "loop.json"
    loop.symlink_to(loop)
    with pytest.raises(ValueError) as error:
        check_output_paths({"--summary": loop}, {})
    one_line(error, f"--summary {loop}", "symbolic links")


def test_a_link_to_an_input_is_the_input(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("kept")
    link = tmp_path / "link.json"
    link.symlink_to(scenario)
    with pytest.raises(ValueError) as error:
        check_output_paths({"--summary": link}, {"scenario": scenario})
    one_line(error, f"--summary {link}", "is the scenario")
    assert scenario.read_text() == "kept"


# --- Devices and pipes ----------------------------------------------------------------------------


def read_all_in_a_thread(path: Path) -> tuple[threading.Thread, list]:
    """Starts a reader of ``path`` (a FIFO or a terminal's master); returns it and a list
    that gets the bytes read."""
    received = []

    def read():
        with open(path, "rb") as reader:
            received.append(reader.read())
    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread, received


@pytest.mark.parametrize("through_a_link", [False, True])
def test_a_named_pipe_is_accepted_and_written_in_place(tmp_path, through_a_link):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    target = fifo
    if through_a_link:
        target = tmp_path / "link.csv"
        target.symlink_to(fifo)
    check_output_paths({"--csv": target}, {})
    thread, received = read_all_in_a_thread(fifo)
    write_text_atomically(target, "t_s,x\n0.0,1.0\n")
    thread.join(timeout=10)
    assert received == [b"t_s,x\n0.0,1.0\n"]
    assert stat.S_ISFIFO(fifo.lstat().st_mode)
    assert sorted(tmp_path.iterdir()) == sorted({fifo, target})
    assert target.is_symlink() == through_a_link


def test_a_terminal_is_accepted_and_written_in_place(tmp_path):
    master, follower = os.openpty()
    try:
        terminal = Path(os.ttyname(follower))
        assert is_stream(terminal)
        check_output_paths({"--csv": terminal}, {})
        with atomic_output(terminal) as written:
            assert written == terminal
            with open(written, "w") as file:
                file.write("row\n")
        assert os.read(master, 100).replace(b"\r", b"") == b"row\n"
    finally:
        os.close(follower)
        os.close(master)


def test_a_pipe_that_is_an_input_is_still_refused(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(ValueError) as error:
        check_output_paths({"--csv": fifo}, {"log": fifo})
    one_line(error, f"--csv {fifo}", "is the log this run reads")


def test_a_socket_is_still_refused(tmp_path):
    path = tmp_path / "socket"
    with socket.socket(socket.AF_UNIX) as listener:
        listener.bind(os.fspath(path))
        with pytest.raises(ValueError) as error:
            check_output_paths({"--csv": path}, {})
    one_line(error, f"--csv {path}", "is not a regular file, a character device or a pipe")



# --- The check creates nothing ----------------------------------------------------------------


def test_the_check_creates_no_folder(tmp_path):
    summary = tmp_path / "missing" / "dir" / "x.json"
    check_output_paths({"--summary": summary}, {})
    assert list(tmp_path.iterdir()) == []
    write_text_atomically(summary, "new")
    assert summary.read_text() == "new"


def test_a_later_failing_output_leaves_no_folder_of_an_earlier_one(tmp_path):
    with pytest.raises(ValueError) as error:
        check_output_paths({"--summary": tmp_path / "new" / "s.json",
                            "--html": Path("/proc/x.html")}, {})
    one_line(error, "--html /proc/x.html", "cannot write in /proc")
    assert list(tmp_path.iterdir()) == []


def test_an_output_under_a_missing_folder_of_proc_fails(tmp_path):
    with pytest.raises(ValueError) as error:
        check_output_paths({"--html": Path("/proc/missing/x.html")}, {})
    one_line(error, "--html /proc/missing/x.html", "cannot write in /proc")
    assert not Path("/proc/missing").exists()


# --- Inside an input folder -----------------------------------------------------------------------


@pytest.fixture
def bag(tmp_path) -> Path:
    """A folder input, as a ROS 2 bag is: metadata.yaml and its data file."""
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (folder / "bag_0.mcap").write_bytes(b"\x89MCAP0\r\n")
    return folder


@pytest.mark.parametrize("inside", ["metadata.yaml", "new.csv", "sub/new.csv"])
def test_an_output_inside_an_input_folder_is_refused(tmp_path, bag, inside):
    output = bag / inside
    with pytest.raises(ValueError) as error:
        check_output_paths({"--csv": output}, {"log": bag})
    one_line(error, f"--csv {output}", f"inside the log {bag}")
    assert sorted(path.name for path in bag.iterdir()) == ["bag_0.mcap", "metadata.yaml"]


def test_a_link_into_an_input_folder_is_refused(tmp_path, bag):
    link = tmp_path / "out.csv"
    link.symlink_to(bag / "metadata.yaml")
    with pytest.raises(ValueError) as error:
        check_output_paths({"--csv": link}, {"log": bag})
    one_line(error, f"--csv {link}", "inside the log")


def test_an_output_beside_an_input_folder_is_accepted(tmp_path, bag):
    check_output_paths({"--csv": tmp_path / "bag.csv", "--tum": tmp_path / "bag2" / "x.tum"},
                       {"log": bag})
