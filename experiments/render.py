#!/usr/bin/env python
"""Renders a validation episode of a finished run: MPQ(λ) beside biased MPPI on the same start.

Reads the run's settings and learned Q (``q_final.msgpack``) from its folder, plays validation
episode ``--start`` in the true world twice, planning on the biased model with MPQ(λ) at its
final λ and with plain MPPI (λ = 1, no Q), and writes the two side by side as an animated GIF,
each panel titled with its method and episode reward. MuJoCo's own renderer, headless: OSMesa
(``apt-get install libosmesa6``) or EGL (``libegl1``), chosen with ``MUJOCO_GL`` (default
osmesa).

    python experiments/render.py results/peg-screen-s0.16-authors/authors --out peg.gif
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from harness import cli, errors  # noqa: E402  (light)

GL_HINT = {"osmesa": "apt-get install libosmesa6", "egl": "apt-get install libegl1 libgl1-mesa-dri"}


def episodes(run, start: int):
    """(label, reward, qpos [L, nq], mocap [L, m, 3] or None) of MPQ(λ) and of biased MPPI."""
    import jax
    import numpy as np
    from mpqjax import evaluate

    env = run.env
    one = jax.tree.map(lambda x: x[start:start + 1], run.starts)
    out = []
    mpq = ("MPQ(λ), adaptive λ" if run.config.get("lambda_rule") == "adaptive"
           else f"MPQ(λ), λ = {run.lambda_final:g}")
    for label, lam, q_fn in ((mpq, run.lambda_final, run.q_fn),
                             ("MPPI, biased model", 1.0, None)):
        config, params = run.mppi(lam)
        res = jax.jit(lambda k: evaluate.run_episodes(
            k, env, config, params, run.true_model, run.biased_model, one,
            run.config["episode_length"], q_fn, keep_states=True))(jax.random.PRNGKey(start))
        states = jax.tree.map(lambda x: np.asarray(x[0]), res.states)
        mocap = None
        if hasattr(env, "mocap") and hasattr(env, "walls"):  # peg: the hole's bodies
            mocap = np.asarray(jax.vmap(lambda s: env.mocap(env.walls(run.true_model, s)))(
                jax.tree.map(jax.numpy.asarray, states)))
        qpos = states.qpos if hasattr(states, "qpos") else states.data.qpos  # Playground's State
        out.append((label, float(res.reward[0]), qpos, mocap))
    return out


def frames(mj_model, qpos, mocap, width: int, height: int, zoom: float = 1.0):
    """[L, height, width, 3] uint8: the states drawn by MuJoCo's renderer."""
    import mujoco
    import numpy as np
    # the tasks' files define no lights for pictures: a brighter headlight; the default free
    # camera frames the whole model (table, rail), ``zoom`` moves it closer
    mj_model.vis.headlight.ambient[:] = 0.45
    mj_model.vis.headlight.diffuse[:] = 0.65
    camera = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(mj_model, camera)
    camera.distance /= zoom
    data = mujoco.MjData(mj_model)
    renderer = mujoco.Renderer(mj_model, height, width)
    try:
        images = []
        for t in range(qpos.shape[0]):
            data.qpos[:] = qpos[t]
            if mocap is not None:
                data.mocap_pos[:] = mocap[t]
            mujoco.mj_forward(mj_model, data)
            renderer.update_scene(data, camera)
            images.append(renderer.render().copy())
        return np.stack(images)
    finally:
        renderer.close()  # before interpreter exit, or the GL context's destructor complains


def write_gif(path: str, panels, fps: int) -> None:
    """panels: [(title, frames [L, h, w, 3])], drawn side by side with their titles."""
    from PIL import Image, ImageDraw, ImageFont
    try:  # Debian's fonts-dejavu-core; PIL's own bitmap font has no λ
        font = ImageFont.truetype("DejaVuSans.ttf", 13)
    except OSError:
        font = ImageFont.load_default()
        panels = [(title.replace("λ", "lambda"), f) for title, f in panels]
    n = min(f.shape[0] for _, f in panels)
    h, w = panels[0][1].shape[1:3]
    out = []
    for t in range(n):
        canvas = Image.new("RGB", (w * len(panels), h + 22), "white")
        draw = ImageDraw.Draw(canvas)
        for i, (title, f) in enumerate(panels):
            canvas.paste(Image.fromarray(f[t]), (i * w, 22))
            draw.text((i * w + 6, 4), title, fill="black", font=font)
        out.append(canvas)
    out[0].save(path, save_all=True, append_images=out[1:], duration=int(1000 / fps), loop=0)


def gl_failure():
    """None if MuJoCo can render headless here, else the error's type name. A renderer that
    fails to start leaves a half-made GL context whose ``__del__`` fails again when it is
    collected (a second traceback after the one line): that report is silenced here, where the
    context is collected."""
    import gc
    import mujoco
    hook, sys.unraisablehook = sys.unraisablehook, lambda _: None
    try:
        try:
            mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()
            return None
        except Exception as e:
            name = type(e).__name__
        gc.collect()  # the context, once the traceback that held it is gone
        return name
    finally:
        sys.unraisablehook = hook


def main(argv=None) -> int:
    """Bad input (flags, a run that cannot be read, no OpenGL): one line, exit 2."""
    return errors.guard("render.py", _main, argv)


def _main(argv) -> int:
    p = cli.Parser(prog="render.py", description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a finished run folder with results.json and q_final.msgpack")
    p.add_argument("--out", required=True, help="the GIF to write (must not exist)")
    p.add_argument("--start", type=int, default=0, help="which validation start [default: 0]")
    p.add_argument("--row", type=int, default=0,
                   help="which trajectory (grid point x seed) of the kept Q [default: 0]")
    p.add_argument("--width", type=int, default=320, help="pixels per panel [default: 320]")
    p.add_argument("--height", type=int, default=240, help="pixels per panel [default: 240]")
    p.add_argument("--fps", type=int, default=20, help="frames per second [default: 20]")
    p.add_argument("--zoom", type=float, default=1.0,
                   help="camera closer by this factor than the view of the whole model "
                        "[default: 1]")
    args = p.parse_args(argv)
    if os.path.exists(args.out):
        raise cli.UsageError(f"--out {args.out} exists; refusing to overwrite it")
    if not args.zoom > 0:
        raise cli.UsageError(f"--zoom must be > 0, got {args.zoom}")
    for name in ("width", "height", "fps"):
        if getattr(args, name) < 1:
            raise cli.UsageError(f"--{name} must be >= 1, got {getattr(args, name)}")
    failure = gl_failure()
    if failure is not None:  # no OpenGL library for headless rendering
        gl = os.environ["MUJOCO_GL"]
        raise cli.UsageError(f"MuJoCo cannot render headless with MUJOCO_GL={gl} "
                             f"({failure}); install it: {GL_HINT.get(gl, 'an OpenGL library')}")
    from harness import saved
    run = saved.load(args.run, args.row)
    n = run.config["eval_episodes"]
    if not 0 <= args.start < n:
        raise cli.UsageError(f"--start {args.start}: the run has {n} validation starts")
    panels = []
    for label, reward, qpos, mocap in episodes(run, args.start):
        images = frames(run.env.mj_model, qpos, mocap, args.width, args.height, args.zoom)
        panels.append((f"{label}: reward {reward:.1f}", images))
        print(f"{label}: episode reward {reward:.2f}")
    write_gif(args.out, panels, args.fps)
    print(f"wrote {args.out} ({panels[0][1].shape[0]} frames)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
