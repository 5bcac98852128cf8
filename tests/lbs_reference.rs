//! The CPU skinning reference against an independent, direct evaluation of the smplx formulas:
//! dense arrays, nalgebra's quaternion-based axis-angle rotations and 4x4 homogeneous transforms.

use ehm_gpu::model::{lbs, synth, Motion, NUM_JOINTS, PARENTS, VERTEX_KEYPOINTS};
use nalgebra::{Matrix4, Rotation3, Vector3, Vector4};

/// Direct evaluation of frame `t`: (vertices V x 3, joints 73 x 3).
fn direct(m: &synth::SynthModel, motion: &Motion, t: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let nv = m.v_template.nrows();
    let betas = motion.betas_at(t);
    let pose = motion.full_pose(t);
    let shaped: Vec<Vector3<f64>> = (0..nv)
        .map(|v| {
            Vector3::from_fn(|k, _| {
                m.v_template[[v, k]]
                    + (0..16)
                        .map(|l| m.shapedirs[[v, k, l]] * betas[l])
                        .sum::<f64>()
            })
        })
        .collect();
    let rest: Vec<Vector3<f64>> = (0..NUM_JOINTS)
        .map(|j| (0..nv).map(|v| shaped[v] * m.j_regressor[[j, v]]).sum())
        .collect();
    let rots: Vec<nalgebra::Matrix3<f64>> = (0..NUM_JOINTS)
        .map(|j| {
            Rotation3::from_scaled_axis(Vector3::new(pose[3 * j], pose[3 * j + 1], pose[3 * j + 2]))
                .into_inner()
        })
        .collect();
    let mut feat = vec![0.0; 459];
    for j in 1..NUM_JOINTS {
        let d = rots[j] - nalgebra::Matrix3::identity();
        for a in 0..3 {
            for b in 0..3 {
                feat[9 * (j - 1) + 3 * a + b] = d[(a, b)];
            }
        }
    }
    let mut g: Vec<Matrix4<f64>> = Vec::with_capacity(NUM_JOINTS);
    for j in 0..NUM_JOINTS {
        let off = if j == 0 {
            rest[0]
        } else {
            rest[j] - rest[PARENTS[j] as usize]
        };
        let mut local = Matrix4::identity();
        local.fixed_view_mut::<3, 3>(0, 0).copy_from(&rots[j]);
        local.fixed_view_mut::<3, 1>(0, 3).copy_from(&off);
        let gj = if j == 0 {
            local
        } else {
            g[PARENTS[j] as usize] * local
        };
        g.push(gj);
    }
    let a: Vec<Matrix4<f64>> = (0..NUM_JOINTS)
        .map(|j| g[j] * Matrix4::new_translation(&-rest[j]))
        .collect();
    let tr = Vector3::new(
        motion.trans[[t, 0]],
        motion.trans[[t, 1]],
        motion.trans[[t, 2]],
    );
    let verts: Vec<[f64; 3]> = (0..nv)
        .map(|v| {
            let vp = shaped[v]
                + Vector3::from_fn(|k, _| {
                    (0..459)
                        .map(|e| m.posedirs[[v, k, e]] * feat[e])
                        .sum::<f64>()
                });
            let mut mv = Matrix4::zeros();
            for (j, aj) in a.iter().enumerate().take(NUM_JOINTS) {
                mv += aj * m.weights[[v, j]];
            }
            let x = mv * Vector4::new(vp.x, vp.y, vp.z, 1.0);
            [x.x + tr.x, x.y + tr.y, x.z + tr.z]
        })
        .collect();
    let mut joints: Vec<[f64; 3]> = (0..NUM_JOINTS)
        .map(|j| {
            let p = g[j].fixed_view::<3, 1>(0, 3) + tr;
            [p.x, p.y, p.z]
        })
        .collect();
    joints.extend(VERTEX_KEYPOINTS.iter().map(|(_, vid)| verts[*vid]));
    (verts, joints)
}

#[test]
fn cpu_skinning_matches_direct_evaluation() {
    let sm = synth::generate(5);
    let model = sm.to_model("synthetic");
    // Random poses; zero and near-zero rotations; angles near pi.
    let mut motion = Motion::random(4, 21, 3.0);
    let mut special = Motion::zeros(4);
    special.betas = motion.betas.clone();
    let mut p = [0.0; 156];
    special.set_full_pose(0, &p);
    for (j, x) in p.iter_mut().enumerate() {
        *x = 1e-9 * ((j % 7) as f64 - 3.0);
    }
    special.set_full_pose(1, &p);
    for j in 0..52 {
        let axis = Vector3::new(1.0, (j % 3) as f64 - 1.0, 0.5).normalize();
        let angle = std::f64::consts::PI - 1e-7 * j as f64;
        for k in 0..3 {
            p[3 * j + k] = axis[k] * angle;
        }
    }
    special.set_full_pose(2, &p);
    for (j, x) in p.iter_mut().enumerate() {
        *x = if j % 3 == 0 {
            std::f64::consts::PI - 1e-5
        } else {
            1e-6
        };
    }
    special.set_full_pose(3, &p);
    for k in 0..3 {
        special.trans[[3, k]] = 0.7 * k as f64;
    }
    // Concatenate: random frames first.
    let frames = 8;
    let mut all = Motion::zeros(frames);
    all.betas = motion.betas.clone();
    for t in 0..4 {
        all.set_full_pose(t, &motion.full_pose(t));
        all.set_full_pose(4 + t, &special.full_pose(t));
        for k in 0..3 {
            all.trans[[t, k]] = motion.trans[[t, k]];
            all.trans[[4 + t, k]] = special.trans[[t, k]];
        }
    }
    motion = all;
    let out = lbs::skin(&model, &motion, true);
    for t in 0..frames {
        let (v, j) = direct(&sm, &motion, t);
        let dv = v
            .iter()
            .enumerate()
            .map(|(i, x)| {
                (0..3)
                    .map(|k| (x[k] - out.vertices[[t, i, k]]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        let dj = j
            .iter()
            .enumerate()
            .map(|(i, x)| {
                (0..3)
                    .map(|k| (x[k] - out.joints[[t, i, k]]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        assert!(
            dv < 1e-9 && dj < 1e-9,
            "frame {t}: vertices {dv:e}, joints {dj:e}"
        );
    }
}
