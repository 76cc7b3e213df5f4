"""Watch a policy: episodes of a model recorded as MP4 files with gymnasium's RecordVideo.

The frames come from the task's ``render_mode="rgb_array"`` (PyBullet's software renderer or
highway-env's pygame surface, both headless) and moviepy writes them (its ffmpeg ships inside the
``imageio-ffmpeg`` wheel, so nothing is downloaded at run time).
"""

from __future__ import annotations

from pathlib import Path

from diam.errors import DiamError


def check_video_support() -> None:
    """One line, before any work, where the optional video packages are missing."""
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise DiamError("recording video needs moviepy: pip install 'diam[video]' (uv: --all-extras)") from None


def record_episodes(model, task: str, folder: Path, episodes: int, seed: int, name_prefix: str) -> list[Path]:
    """Run ``episodes`` deterministic episodes of ``model`` on ``task`` (env seeds ``seed``,
    ``seed + 1``, ...) and write one ``<name_prefix>-episode-<i>.mp4`` each into ``folder``."""
    import gymnasium as gym
    from gymnasium.wrappers import RecordVideo

    from diam.wrappers import resolve_task

    check_video_support()
    folder = Path(folder)
    env = RecordVideo(gym.make(resolve_task(task).task_id, render_mode="rgb_array"), video_folder=str(folder),
                      episode_trigger=lambda i: True, name_prefix=name_prefix, disable_logger=True)
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            state, start, done = None, True, False
            while not done:
                action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
                obs, _, terminated, truncated, _ = env.step(action)
                start, done = False, terminated or truncated
    finally:
        env.close()
    return sorted(folder.glob(f"{name_prefix}-episode-*.mp4"))
