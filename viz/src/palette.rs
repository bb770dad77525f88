//! Colors: one per mode (largest mode first, as `dpdata_modes::kmeans` orders them) and a heat map.

/// Mode colors (the matplotlib `tab10` palette): mode 0 blue, 1 orange, 2 green, 3 red, ...
pub const MODE_COLORS: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// The color of mode `mode` (the palette repeats after ten modes).
pub fn mode_color(mode: usize) -> [u8; 3] {
    MODE_COLORS[mode % MODE_COLORS.len()]
}

/// Color stops of the heat map (black, purple, red, orange, pale yellow: `inferno`-like).
const HEAT: [[f64; 3]; 5] = [
    [0.0, 0.0, 4.0],
    [87.0, 16.0, 110.0],
    [188.0, 55.0, 84.0],
    [249.0, 142.0, 9.0],
    [252.0, 255.0, 164.0],
];

/// The heat-map color of `t` in [0, 1] (clamped).
pub fn heat(t: f64) -> [u8; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let scaled = t * (HEAT.len() - 1) as f64;
    let i = (scaled.floor() as usize).min(HEAT.len() - 2);
    let f = scaled - i as f64;
    let mut rgb = [0u8; 3];
    for (c, out) in rgb.iter_mut().enumerate() {
        *out = (HEAT[i][c] + f * (HEAT[i + 1][c] - HEAT[i][c])).round() as u8;
    }
    rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_runs_from_dark_to_light_and_clamps() {
        assert_eq!(heat(0.0), [0, 0, 4]);
        assert_eq!(heat(1.0), [252, 255, 164]);
        assert_eq!(heat(-3.0), heat(0.0));
        assert_eq!(heat(f64::NAN), heat(0.0));
        assert_eq!(heat(0.25), [87, 16, 110]);
        let brightness = |c: [u8; 3]| c.iter().map(|x| *x as u32).sum::<u32>();
        assert!((0..10)
            .all(|i| brightness(heat(i as f64 / 10.0)) < brightness(heat((i + 1) as f64 / 10.0))));
        assert_eq!(mode_color(0), [31, 119, 180]);
        assert_eq!(mode_color(10), mode_color(0));
    }
}
