"""A stockpile against a steep rock face.  The ground is flat for x < 1; a rock face
rises at slope 3 (k = 0.8) to a plateau at height 1.2.  A conveyor pours onto the
ground next to the face: the stockpile leans on the face and climbs it at slope k,
the face above it stays bare.
Writes out/rock_face.pvd, out/rock_face.png (surface, coloured by thickness) and
out/rock_face_profile.png (a section across the face).

Run:  python examples/rock_face.py
"""

import numpy as np

import femsand as fs

FACE, SLOPE, TOP, K = 1.0, 3.0, 1.2, 0.8


def support(x, y):
    return np.clip(SLOPE * (x - FACE), 0.0, TOP)


def main(out="out", small=False):
    dom = fs.Domain.rectangle((0.0, 0.0), (2.0, 1.0), h=0.1 if small else 0.03, open="left")
    source = fs.DiskSource((0.75, 0.5), 0.08, 1.0)
    model = fs.VariationalModel(dom, k=K, support=support, source=source)
    res = model.run(
        t_end=0.3 if small else 0.8,
        dt=0.1 if small else 0.04,
        output=f"{out}/rock_face",
        progress=not small,
    )
    fs.plot_surface(res, f"{out}/rock_face.png", color_by="thickness")
    fs.plot_profile(res, (0.0, 0.5), (2.0, 0.5), f"{out}/rock_face_profile.png")
    print(res.mass_balance_line())
    return res


if __name__ == "__main__":
    main()
