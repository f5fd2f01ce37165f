import matplotlib.pyplot as plt

from workers.plots import TITLE_CHARS_PER_INCH, fitted_title, training_curve

LONG = "dynamics cnn_lstm/carry on dry_cloth: 4800 train / 1200 held-out episodes (loss in position-scale units)"


def test_a_long_title_is_broken_into_lines_that_fit_the_figure():
    lines = fitted_title(LONG, 6.0).splitlines()
    assert len(lines) == 2
    assert all(len(line) <= 6.0 * TITLE_CHARS_PER_INCH for line in lines)
    assert " ".join(lines) == LONG  # no word lost or cut
    assert fitted_title("short", 6.0) == "short"


def test_a_training_curve_is_written_as_a_png(tmp_path):
    path = training_curve({"train": [1.0, 0.8, 0.6], "validation": [1.0, 0.9, 0.85]}, tmp_path / "curve.png",
                          title=LONG, best_epoch=2)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    height, width, _ = plt.imread(path).shape
    assert width > height > 100
