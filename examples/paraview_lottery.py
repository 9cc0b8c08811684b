"""A ParaView picture of the lottery drum (`make demo`'s output), rendered off screen.

    xvfb-run -a pvpython examples/paraview_lottery.py out/lottery docs/lottery_paraview.png

Opens ``lottery.xmf`` and ``lottery_walls.xmf`` with ParaView's default reader (what
File > Open picks), draws the balls as spheres (Point Gaussian, scaled by ``radius``,
coloured by ``species``) and the drum's walls as a translucent surface, looks along the
drum's axis (+x) and saves the frame nearest ``--time`` (default: 3 s, the drum turning
fast) as a PNG. Runs under pvpython, not the hidem virtual environment.
"""

import argparse
import os

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetAnimationScene,
                             GetColorTransferFunction, OpenDataFile, Render,
                             SaveScreenshot, Show)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", help="the demo's output folder (lottery.xmf in it)")
    ap.add_argument("png", help="the picture to write")
    ap.add_argument("--time", type=float, default=3.0, help="simulated time [s]")
    ap.add_argument("--size", default="800x800", help="WIDTHxHEIGHT in pixels")
    a = ap.parse_args()
    w, h = (int(x) for x in a.size.split("x"))
    balls = OpenDataFile(os.path.join(a.folder, "lottery.xmf"))
    walls = OpenDataFile(os.path.join(a.folder, "lottery_walls.xmf"))
    times = list(balls.TimestepValues)
    t = min(times, key=lambda x: abs(x - a.time))
    scene = GetAnimationScene()
    scene.UpdateAnimationUsingDataTimeSteps()
    scene.AnimationTime = t
    view = GetActiveViewOrCreate("RenderView")
    view.ViewSize = [w, h]
    view.ViewTime = t
    view.OrientationAxesVisibility = 0
    view.Background = [1.0, 1.0, 1.0]
    try:                                 # ParaView >= 5.10 keeps a palette of its own
        view.UseColorPaletteForBackground = 0
    except AttributeError:
        pass
    b = Show(balls, view)
    b.SetRepresentationType("Point Gaussian")
    b.ScaleByArray = 1
    b.SetScaleArray = ["POINTS", "radius"]
    b.ScaleTransferFunction.Points = [0.0, 0.0, 0.5, 0.0, 1.0, 1.0, 0.5, 0.0]
    b.GaussianRadius = 1.0
    b.ShaderPreset = "Sphere"
    ColorBy(b, ("POINTS", "species"))
    lut = GetColorTransferFunction("species")
    lut.ApplyPreset("Rainbow Uniform", True)
    lut.RescaleTransferFunction(0.0, 1.0)
    s = Show(walls, view)
    s.SetRepresentationType("Surface")
    s.DiffuseColor = [0.6, 0.6, 0.65]
    s.Opacity = 0.2
    s.ColorArrayName = [None, ""]
    # along the drum's axis (+x), gravity down the screen
    view.CameraPosition = [3.0, 0.0, 0.0]
    view.CameraFocalPoint = [0.0, 0.0, 0.0]
    view.CameraViewUp = [0.0, 0.0, 1.0]
    view.CameraParallelProjection = 1
    view.ResetCamera()
    Render(view)
    SaveScreenshot(a.png, view, ImageResolution=[w, h])
    print(f"paraview_lottery: {a.png} at t = {t:.3f} s ({len(times)} time steps)")


if __name__ == "__main__":
    main()
