"""The progress bar that ``icedrift run`` and ``icedrift ensemble`` give the pipeline."""
import io

from rich.console import Console

from forecast.runcli import progress_bar


def test_quiet_gives_no_callback():
    console = Console(file=io.StringIO(), force_terminal=True)
    with progress_bar(console, "seed", show=False) as progress:
        assert progress is None
    assert console.file.getvalue() == ""


def test_the_callback_names_the_scene_and_the_stage():
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=100)
    with progress_bar(console, "liaodong-1999", show=True) as progress:
        progress(0.5, "simulate")
    # the bar is drawn once more when it stops, then erased (transient): the text stays in the stream
    shown = out.getvalue()
    assert "liaodong-1999: simulate" in shown and "50%" in shown
