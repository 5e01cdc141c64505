//! Scalar math through `libm`: the same correctly-rounded-or-close results with or without std,
//! on every platform, so a seeded run is bit-for-bit the same wherever it runs.

#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}
#[inline]
pub fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}
#[inline]
pub fn acos(x: f64) -> f64 {
    libm::acos(x)
}
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

/// The angle `x` wrapped into [−π, π]; `x` itself (the same bits) when it is already there.
#[inline]
pub fn wrap_angle(x: f64) -> f64 {
    use core::f64::consts::{PI, TAU};
    if (-PI..=PI).contains(&x) {
        x
    } else {
        let w = x - TAU * libm::round(x / TAU);
        // Rounding can leave w a hair outside ±π; the next turn fixes it.
        if w > PI {
            w - TAU
        } else if w < -PI {
            w + TAU
        } else {
            w
        }
    }
}
