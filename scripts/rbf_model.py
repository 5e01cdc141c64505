"""A model file's RBF network (SPEC §7) in numpy, for the analysis scripts.

    from rbf_model import Model
    m = Model("models/default.safetensors")
    tau = m(x)                 # torques of the rows of raw inputs x [n, 10]
    for rows, phi in m.phi(x):  # φ = exp(−γ‖x_n − c‖²) of a block of rows, [rows, N]
        ...

Rows are taken in blocks so that the [rows, N] kernel stays small. x is SPEC §3's input (world
frame); a model whose metadata says `input_frame = "arm"` (format version 2) turns each row's tip
error by −q1 and drops q1 first, as `reach_shared::rbf::InputFrame::Arm` does; one whose metadata
has `yaw_scale = "power,floor,reference"` (format version 3) multiplies its yaw output by
(max(H11(q), floor) / reference)^power, H11 the nominal arm's yaw inertia, as
`reach_shared::rbf::YawScale` does (here from the two rods by hand: the same to rounding). Needs
numpy and safetensors.
"""
import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

BLOCK = 2000


class Model:
    def __init__(self, path):
        m = load_file(path)
        self.centers, self.gamma = m["centers"], m["gamma"][0]
        self.weights, self.bias = m["weights"], m["bias"]
        self.input_mean, self.input_scale = m["input_mean"], m["input_scale"]
        self.output_mean, self.output_scale = m["output_mean"], m["output_scale"]
        self._cc = (self.centers**2).sum(1)[None, :]
        with safe_open(path, "np") as f:
            self.frame = (f.metadata() or {}).get("input_frame", "world")
        if self.frame not in ("world", "arm"):
            raise ValueError(f"{path}: input_frame {self.frame!r} is not world or arm")
        with safe_open(path, "np") as f:
            ys = (f.metadata() or {}).get("yaw_scale")
        self.yaw_scale = None if ys is None else [float(v) for v in ys.split(",")]

    def frame_input(self, x):
        """x in the network's frame (a copy for the arm frame, x itself for the world)."""
        if self.frame == "world":
            return x
        a = np.array(x, dtype=float)
        s, c = np.sin(x[:, 0]), np.cos(x[:, 0])
        a[:, 0] = 0.0
        a[:, 6] = c * x[:, 6] + s * x[:, 7]
        a[:, 7] = -s * x[:, 6] + c * x[:, 7]
        return a

    def phi(self, x):
        """Yields (slice of rows, φ of those rows) block by block."""
        for i in range(0, len(x), BLOCK):
            xn = (self.frame_input(x[i : i + BLOCK]) - self.input_mean) / self.input_scale
            d2 = (xn**2).sum(1)[:, None] + self._cc - 2 * xn @ self.centers.T
            yield slice(i, i + len(xn)), np.exp(-self.gamma * np.maximum(d2, 0))

    def yaw_factor(self, x):
        """The yaw output's factor per row (1 without a yaw scale)."""
        if self.yaw_scale is None:
            return np.ones(len(x))
        power, floor, ref = self.yaw_scale
        m, l = 5.0, 0.4  # each rod (SPEC §1)
        c2, c23 = np.cos(x[:, 1]), np.cos(x[:, 1] + x[:, 2])
        a = l * c2
        h11 = m * l * l * c2 * c2 / 3 + m * (a * a + a * c23 * l + c23 * c23 * l * l / 3)
        return (np.maximum(h11, floor) / ref) ** power

    def __call__(self, x):
        out = [p @ self.weights + self.bias for _, p in self.phi(x)]
        y = np.vstack(out) * self.output_scale + self.output_mean
        y[:, 0] *= self.yaw_factor(x)
        return y
