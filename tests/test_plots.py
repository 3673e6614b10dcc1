"""Figures (selftrig_ros.plots) and ``selftrig figures`` (the Pareto sweep and its figures: tests/test_pareto.py)."""

import shutil

import matplotlib.image
import numpy as np
import pytest
import torch

from selftrig_ros import plots
from selftrig_ros.cli import main as selftrig
from selftrig_ros.core.artifacts import save_checkpoint
from selftrig_ros.core.config import ProblemConfig
from selftrig_ros.core.dynamics.model import wrap_angle
from selftrig_ros.core.paths import MODELS_ENV, default_models_dir
from selftrig_ros.core.policies import make_policy
from selftrig_ros.core.evaluation.simulation import EpisodeConfig, simulate_episode
from selftrig_ros.core.stability.taumax import LMI_CARD_FILE, LMI_TABLE_FILE, make_tau_max
from selftrig_ros.core.dp.value_iteration import TrainingConfig, model_card, train_value_function

TINY = TrainingConfig(batch_size=64, max_steps=30, probe_states=100, properties_every=10)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the machine is shared; one state batch at a time gains nothing from threads
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def problem():
    return ProblemConfig()


@pytest.fixture(scope="module")
def tau_max(problem):
    return make_tau_max("lmi", problem)


@pytest.fixture(scope="module")
def tiny_model(problem, tau_max, tmp_path_factory):
    """(value function, checkpoint path) of a 30-step network (not converged: enough to draw)."""
    result = train_value_function(problem=problem, tau_max=tau_max, config=TINY)
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    save_checkpoint(path, result.approximator, model_card(problem=problem, tau_max=tau_max, config=TINY, result=result))
    return result.approximator.predict, path


@pytest.fixture(scope="module")
def episode(problem, tau_max, tiny_model):
    policy = make_policy("adp", problem=problem, tau_max=tau_max, value_fn=tiny_model[0])
    return simulate_episode(problem=problem, policy=policy, config=EpisodeConfig(), seed=0)


def assert_readable_png(path, min_width=600, min_height=400):
    assert path.is_file() and path.stat().st_size > 10_000
    image = matplotlib.image.imread(path)
    height, width = image.shape[:2]
    assert width >= min_width and height >= min_height
    rgb = image[..., :3]
    assert rgb.var() > 0.0
    # Not a blank canvas with a title: a visible share of the pixels is drawn.
    assert (rgb.min(axis=2) < 0.9).mean() > 0.01


def test_value_surface_png(tiny_model, tmp_path):
    path = plots.plot_value_surface(tiny_model[0], w_hat=(1.0, 1.0), extent=70.0, path=tmp_path / "sub" / "fig3.png")
    assert path == tmp_path / "sub" / "fig3.png"
    assert_readable_png(path)


def test_value_surface_rejects_bad_arguments(tiny_model, tmp_path):
    with pytest.raises(ValueError, match="w_hat"):
        plots.plot_value_surface(tiny_model[0], w_hat=(1.0,), path=tmp_path / "x.png")
    with pytest.raises(ValueError, match="non-finite"):
        plots.plot_value_surface(lambda f: np.full(f.shape[0], np.nan), path=tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_triggering_png_from_an_episode(episode, tmp_path):
    path = plots.plot_triggering(episode, path=tmp_path / "fig4.png", detail=(8.0, 11.0))
    assert_readable_png(path)


def test_triggering_png_from_a_trace_without_hold_error(episode, tmp_path):
    trace = plots.TriggeringTrace(times=episode.times, errors=episode.errors, hold_errors=None,
                                  stem_times=episode.transmission_times[:-1], taus=np.diff(episode.transmission_times),
                                  envelope_times=np.zeros(0), tau_maxes=np.zeros(0), switches=np.array([1.83, 8.8]))
    assert_readable_png(plots.plot_triggering(trace, path=tmp_path / "fig4.png", detail=None))
    with pytest.raises(ValueError, match="switches"):
        plots.plot_triggering(trace, path=tmp_path / "x.png", switches=[1.0])
    with pytest.raises(ValueError, match="detail"):
        plots.plot_triggering(episode, path=tmp_path / "x.png", detail=(3.0, 1.0))


def test_hold_error_is_the_latest_estimate_minus_the_true_error(episode):
    error = plots.hold_errors(episode)
    assert error.shape == episode.errors.shape
    for k in (0, 1, 150, 500, episode.times.size - 1):
        latest = max(i for i, t in enumerate(episode.attempt_times) if t <= episode.times[k])
        expected = episode.estimates[latest] - episode.errors[k]
        expected[2] = wrap_angle(expected[2])
        np.testing.assert_allclose(error[k], expected, atol=1e-12)
    # At a transmission on the sample grid (t = 0) e is the estimation error of that update.
    np.testing.assert_allclose(error[0], episode.estimates[0] - episode.true_errors[0], atol=1e-12)


def test_filter_png(episode, tmp_path):
    assert_readable_png(plots.plot_filter(episode, path=tmp_path / "filter.png"))


def test_figures_command_writes_the_three_pngs(tiny_model, tmp_path, capsys):
    out = tmp_path / "figs"
    assert selftrig(["figures", "--out", str(out), "--model", str(tiny_model[1]), "--seed", "1"]) == 0
    printed = capsys.readouterr().out
    for name in ("fig3_value.png", "fig4_triggering.png", "filter_estimate.png"):
        assert_readable_png(out / name)
        assert str(out / name) in printed


def test_figures_command_with_a_missing_explicit_model_is_a_user_error(tmp_path, capsys):
    assert selftrig(["figures", "--out", str(tmp_path), "--model", str(tmp_path / "none.pt")]) == 2
    assert "none.pt" in capsys.readouterr().err


def test_figures_command_falls_back_to_tau_max_without_the_default_model(tmp_path, monkeypatch, capsys):
    models = tmp_path / "models"
    models.mkdir()
    for name in (LMI_TABLE_FILE, LMI_CARD_FILE):
        shutil.copy(default_models_dir() / name, models / name)
    monkeypatch.setenv(MODELS_ENV, str(models))
    assert selftrig(["figures", "--out", str(tmp_path / "figs")]) == 0
    captured = capsys.readouterr()
    assert "tau_max policy instead" in captured.err
    assert not (tmp_path / "figs" / "fig3_value.png").exists()
    assert_readable_png(tmp_path / "figs" / "fig4_triggering.png")
    assert_readable_png(tmp_path / "figs" / "filter_estimate.png")
