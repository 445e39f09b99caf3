//! The CPU's animation frames (`cpu::Frames`, what `btf render --animate` runs without a
//! GPU) shade again only the pixels whose painted direction changed: every frame must still
//! be the frame a whole render gives, bit for bit, as strokes are added, grown and removed.

mod common;

use btf_render::Prepared;
use btf_render::brush::{DirectionTexture, Stroke};

#[test]
fn each_frame_of_an_animation_is_the_whole_render_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let m = common::material(dir.path(), "none", &[("along", 0.0), ("against", 180.0)]);
    let scene = common::scene(dir.path(), &m, "");
    let mut prepared = Prepared::load(&scene, false, true).unwrap();
    let stroke = |points: &[[f32; 2]], radius: f32| Stroke {
        points: points.to_vec(),
        radius,
        softness: 0.5,
    };
    // Nothing painted, one stroke, the same stroke longer, a crossing one, nothing again.
    let sets: Vec<Vec<Stroke>> = vec![
        vec![],
        vec![stroke(&[[0.2, 0.5], [0.5, 0.5]], 0.1)],
        vec![stroke(&[[0.2, 0.5], [0.8, 0.55]], 0.1)],
        vec![
            stroke(&[[0.2, 0.5], [0.8, 0.55]], 0.1),
            stroke(&[[0.5, 0.1], [0.45, 0.9]], 0.15),
        ],
        vec![],
    ];
    let [dw, dh] = prepared.scene.scene.direction_resolution;
    let textures: Vec<DirectionTexture> = sets
        .iter()
        .map(|strokes| {
            let mut d = DirectionTexture::new(dw, dh);
            for s in strokes {
                d.paint(s);
            }
            d
        })
        .collect();
    let animated: Vec<Vec<[f32; 3]>> = {
        let mut frames = prepared.cpu_frames();
        textures.iter().map(|d| frames.frame(d).pixels).collect()
    };
    let mut changed = 0;
    for (i, (d, frame)) in textures.into_iter().zip(&animated).enumerate() {
        prepared.directions = d;
        let whole = prepared.render_cpu();
        assert_eq!(whole.pixels.len(), frame.len());
        for (p, (a, b)) in whole.pixels.iter().zip(frame).enumerate() {
            assert!(
                a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()),
                "frame {i}, pixel {p}: {a:?} rendered whole, {b:?} in the animation"
            );
        }
        if i > 0 && animated[i - 1] != *frame {
            changed += 1;
        }
    }
    // The strokes change the frames (the comparison above is not of five equal images).
    assert_eq!(changed, 4);
}
