//! Random small models: the f32 forward pass against an independent float64 implementation of
//! SPEC.md, the gradient against central finite differences of that implementation (and of the
//! f32 forward itself), and typed errors on bad inputs.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)] // index-style reference maths

use mocap_smpl::{BodyModel, ForwardInput, ModelData, Pose, SmplError, Workspace, SMPL_PARENTS};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const NJ: usize = 24;

fn random_model(rng: &mut StdRng, nv: usize, nb: usize) -> ModelData {
    let mut normal = |s: f32| -> f32 {
        // Sum of uniforms: a cheap bell curve, enough for test data.
        s * (0..4).map(|_| rng.gen_range(-1.0f32..1.0)).sum::<f32>() * 0.87
    };
    let v_template: Vec<f32> = (0..3 * nv).map(|_| normal(0.5)).collect();
    let shapedirs: Vec<f32> = (0..3 * nv * nb).map(|_| normal(0.05)).collect();
    let posedirs: Vec<f32> = (0..3 * nv * 207).map(|_| normal(0.02)).collect();
    let mut j_regressor = vec![0.0f32; NJ * nv];
    let mut weights = vec![0.0f32; nv * NJ];
    for k in 0..NJ {
        let ids: Vec<usize> = (0..5).map(|_| rng.gen_range(0..nv)).collect();
        for &v in &ids {
            j_regressor[k * nv + v] += rng.gen_range(0.1f32..1.0);
        }
        let s: f32 = j_regressor[k * nv..(k + 1) * nv].iter().sum();
        j_regressor[k * nv..(k + 1) * nv].iter_mut().for_each(|x| *x /= s);
    }
    for v in 0..nv {
        let n = rng.gen_range(1..=4);
        for _ in 0..n {
            weights[v * NJ + rng.gen_range(0..NJ)] += rng.gen_range(0.1f32..1.0);
        }
        let s: f32 = weights[v * NJ..(v + 1) * NJ].iter().sum();
        weights[v * NJ..(v + 1) * NJ].iter_mut().for_each(|x| *x /= s);
    }
    ModelData {
        v_template,
        shapedirs,
        num_betas: nb,
        posedirs,
        j_regressor,
        weights,
        faces: vec![[0, 1, 2]],
        parents: SMPL_PARENTS,
    }
}

// ---------------------------------------------------------------------------------------------
// Independent float64 reference, written from SPEC.md with 4x4 matrices as smplx does.

type M4 = [[f64; 4]; 4];

fn mat4_mul(a: &M4, b: &M4) -> M4 {
    let mut o = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            o[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn rodrigues_ref(r: &[f64]) -> [[f64; 3]; 3] {
    let e = 1e-8;
    let theta = ((r[0] + e).powi(2) + (r[1] + e).powi(2) + (r[2] + e).powi(2)).sqrt();
    let k = [r[0] / theta, r[1] / theta, r[2] / theta];
    let kk = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let k2: f64 = (0..3).map(|m| kk[i][m] * kk[m][j]).sum();
            out[i][j] =
                f64::from(u8::from(i == j)) + theta.sin() * kk[i][j] + (1.0 - theta.cos()) * k2;
        }
    }
    out
}

/// Returns (vertices V x 3, joints (24 + extras) x 3), flattened.
fn reference(
    d: &ModelData,
    extra: &[u32],
    betas: &[f64],
    pose: &[f64],
    transl: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let nv = d.num_vertices();
    let nb = d.num_betas;
    let f = |x: f32| f64::from(x);
    let mut v_shaped = vec![0.0; 3 * nv];
    for i in 0..3 * nv {
        v_shaped[i] = f(d.v_template[i])
            + (0..nb).map(|l| betas[l] * f(d.shapedirs[i * nb + l])).sum::<f64>();
    }
    let mut j = vec![[0.0; 3]; NJ];
    for k in 0..NJ {
        for c in 0..3 {
            j[k][c] = (0..nv).map(|v| f(d.j_regressor[k * nv + v]) * v_shaped[3 * v + c]).sum();
        }
    }
    let rots: Vec<_> = (0..NJ).map(|k| rodrigues_ref(&pose[3 * k..3 * k + 3])).collect();
    let mut feat = vec![0.0; 207];
    for k in 1..NJ {
        for a in 0..3 {
            for b in 0..3 {
                feat[(k - 1) * 9 + 3 * a + b] = rots[k][a][b] - f64::from(u8::from(a == b));
            }
        }
    }
    let mut v_posed = v_shaped.clone();
    for i in 0..3 * nv {
        v_posed[i] += (0..207).map(|p| feat[p] * f(d.posedirs[i * 207 + p])).sum::<f64>();
    }
    let mut g: Vec<M4> = Vec::new();
    for k in 0..NJ {
        let p = d.parents[k];
        let t = if p < 0 { j[k] } else { [0, 1, 2].map(|c| j[k][c] - j[p as usize][c]) };
        let mut tk = [[0.0; 4]; 4];
        for a in 0..3 {
            tk[a][..3].copy_from_slice(&rots[k][a]);
            tk[a][3] = t[a];
        }
        tk[3][3] = 1.0;
        g.push(if p < 0 { tk } else { mat4_mul(&g[p as usize], &tk) });
    }
    let mut a_rel = g.clone();
    for k in 0..NJ {
        for r in 0..3 {
            a_rel[k][r][3] -= (0..3).map(|c| g[k][r][c] * j[k][c]).sum::<f64>();
        }
    }
    let mut verts = vec![0.0; 3 * nv];
    for v in 0..nv {
        let mut m = [[0.0; 4]; 4];
        for k in 0..NJ {
            let w = f(d.weights[v * NJ + k]);
            for a in 0..4 {
                for b in 0..4 {
                    m[a][b] += w * a_rel[k][a][b];
                }
            }
        }
        for r in 0..3 {
            verts[3 * v + r] =
                (0..3).map(|c| m[r][c] * v_posed[3 * v + c]).sum::<f64>() + m[r][3] + transl[r];
        }
    }
    let mut joints = Vec::new();
    for k in 0..NJ {
        joints.extend((0..3).map(|c| g[k][c][3] + transl[c]));
    }
    for &e in extra {
        joints.extend_from_slice(&verts[3 * e as usize..3 * e as usize + 3]);
    }
    (verts, joints)
}

// ---------------------------------------------------------------------------------------------

/// Random poses mixing exact zeros, tiny angles (shift regime), moderate angles and angles
/// between pi and 4.5 rad.
fn random_pose(rng: &mut StdRng) -> Vec<f64> {
    let mut pose = Vec::new();
    for k in 0..NJ {
        let axis: [f64; 3] =
            [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let angle = match k % 4 {
            0 => rng.gen_range(0.1..1.2),
            1 => rng.gen_range(3.2..4.5),
            2 => rng.gen_range(1e-9..3e-7),
            _ if k % 8 == 3 => 0.0,
            _ => rng.gen_range(1.5..3.1),
        };
        pose.extend(axis.map(|a| angle * a / n));
    }
    // Round to f32 so the f32 model and the f64 reference see the same inputs.
    pose.iter().map(|&x| f64::from(x as f32)).collect()
}

fn dot(a: &[f64], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x * f64::from(y)).sum()
}

struct Sample {
    betas: Vec<f64>,
    pose: Vec<f64>,
    transl: Vec<f64>,
}

fn random_sample(rng: &mut StdRng, nb: usize) -> Sample {
    let mut u = |s: f64| f64::from((s * rng.gen_range(-1.0..1.0)) as f32);
    Sample {
        betas: (0..nb).map(|_| u(2.0)).collect(),
        pose: Vec::new(),
        transl: (0..3).map(|_| u(1.0)).collect(),
    }
}

fn assert_grad(what: &str, got: &[f32], want: &[f64], rel: f64) {
    let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-3);
    for (i, (&a, &b)) in got.iter().zip(want).enumerate() {
        assert!(
            (f64::from(a) - b).abs() <= rel * scale,
            "{what}[{i}]: analytic {a} vs finite differences {b} (scale {scale})"
        );
    }
}

/// The gradient of `L = <gv, vertices> + <gj, joints>` for a batch, checked entry by entry
/// against central differences of the float64 reference.
fn check_model(seed: u64, nv: usize, nb: usize, batch: usize, extras: &[u32]) {
    let mut rng = StdRng::seed_from_u64(seed);
    let data = random_model(&mut rng, nv, nb);
    let model = BodyModel::new(data.clone()).unwrap().with_extra_keypoints(extras).unwrap();
    let nj = model.num_output_joints();
    let samples: Vec<Sample> = (0..batch)
        .map(|_| {
            let mut s = random_sample(&mut rng, nb);
            s.pose = random_pose(&mut rng);
            s
        })
        .collect();
    let gv: Vec<f32> = (0..batch * 3 * nv).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let gj: Vec<f32> = (0..batch * 3 * nj).map(|_| rng.gen_range(-1.0..1.0)).collect();

    let cat = |f: &dyn Fn(&Sample) -> &Vec<f64>| -> Vec<f32> {
        samples.iter().flat_map(|s| f(s).iter().map(|&x| x as f32)).collect()
    };
    let (betas, pose, transl) = (cat(&|s| &s.betas), cat(&|s| &s.pose), cat(&|s| &s.transl));
    let mut ws = Workspace::new();
    let input = ForwardInput::new(batch, &betas, Pose::Full(&pose)).with_transl(&transl);
    let out = model.forward(&input, &mut ws).unwrap();
    for (i, s) in samples.iter().enumerate() {
        let (rv, rj) = reference(&data, extras, &s.betas, &s.pose, &s.transl);
        let ov = &out.vertices[i * 3 * nv..(i + 1) * 3 * nv];
        let oj = &out.joints[i * 3 * nj..(i + 1) * 3 * nj];
        let ev = ov.iter().zip(&rv).map(|(&a, &b)| (f64::from(a) - b).abs()).fold(0.0, f64::max);
        let ej = oj.iter().zip(&rj).map(|(&a, &b)| (f64::from(a) - b).abs()).fold(0.0, f64::max);
        assert!(
            ev < 1e-5 && ej < 1e-5,
            "seed {seed} sample {i}: vertex error {ev:e}, joint error {ej:e}"
        );
    }
    let g = model.vjp(&mut ws, Some(&gv), Some(&gj)).unwrap();
    let (g_betas, g_pose, g_transl) = (g.betas.to_vec(), g.pose.to_vec(), g.transl.to_vec());

    for (i, s) in samples.iter().enumerate() {
        let gvi = &gv[i * 3 * nv..(i + 1) * 3 * nv];
        let gji = &gj[i * 3 * nj..(i + 1) * 3 * nj];
        let loss = |b: &[f64], p: &[f64], t: &[f64]| {
            let (v, j) = reference(&data, extras, b, p, t);
            dot(&v, gvi) + dot(&j, gji)
        };
        let mut fd_betas = Vec::new();
        for l in 0..nb {
            let h = 1e-6;
            let (mut bp, mut bm) = (s.betas.clone(), s.betas.clone());
            bp[l] += h;
            bm[l] -= h;
            fd_betas
                .push((loss(&bp, &s.pose, &s.transl) - loss(&bm, &s.pose, &s.transl)) / (2.0 * h));
        }
        let mut fd_pose = Vec::new();
        for q in 0..72 {
            // smplx's rotation is smooth in r everywhere (it depends on theta only through
            // sin(theta)/theta and (1 - cos(theta))/theta^2 of the shifted norm), so one step
            // serves tiny and large angles alike.
            let h = 1e-6;
            let (mut pp, mut pm) = (s.pose.clone(), s.pose.clone());
            pp[q] += h;
            pm[q] -= h;
            fd_pose.push(
                (loss(&s.betas, &pp, &s.transl) - loss(&s.betas, &pm, &s.transl)) / (2.0 * h),
            );
        }
        let mut fd_transl = Vec::new();
        for c in 0..3 {
            let h = 1e-6;
            let (mut tp, mut tm) = (s.transl.clone(), s.transl.clone());
            tp[c] += h;
            tm[c] -= h;
            fd_transl
                .push((loss(&s.betas, &s.pose, &tp) - loss(&s.betas, &s.pose, &tm)) / (2.0 * h));
        }
        let tag = format!("seed {seed} sample {i}");
        assert_grad(&format!("{tag} d betas"), &g_betas[i * nb..(i + 1) * nb], &fd_betas, 1e-4);
        assert_grad(&format!("{tag} d pose"), &g_pose[i * 72..(i + 1) * 72], &fd_pose, 1e-4);
        assert_grad(&format!("{tag} d transl"), &g_transl[i * 3..(i + 1) * 3], &fd_transl, 1e-4);
    }
}

#[test]
fn gradient_matches_finite_differences_batch_1() {
    check_model(1, 40, 10, 1, &[]);
    check_model(2, 37, 3, 1, &[0, 5, 36]);
}

#[test]
fn gradient_matches_finite_differences_batched() {
    // Batches of 2 and more take the gemm path for the blend products.
    check_model(3, 300, 10, 3, &[7, 7, 299]);
    check_model(4, 25, 1, 5, &[]);
}

#[test]
fn gradient_matches_finite_differences_of_the_f32_forward() {
    // Self-consistency of the shipped f32 code: FD of our own forward (f64 loss accumulation,
    // step sized for f32) against our vjp on moderate poses.
    let mut rng = StdRng::seed_from_u64(11);
    let (nv, nb) = (60, 10);
    let model = BodyModel::new(random_model(&mut rng, nv, nb)).unwrap();
    let betas: Vec<f32> = (0..nb).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let pose: Vec<f32> = (0..69).map(|_| rng.gen_range(-0.8..0.8)).collect();
    let gv: Vec<f32> = (0..3 * nv).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let gj: Vec<f32> = (0..72).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let mut ws = Workspace::new();
    let mut loss = |p: &[f32]| {
        let out = model.forward(&ForwardInput::new(1, &betas, Pose::Body(p)), &mut ws).unwrap();
        let v: Vec<f64> = out.vertices.iter().map(|&x| f64::from(x)).collect();
        let j: Vec<f64> = out.joints.iter().map(|&x| f64::from(x)).collect();
        dot(&v, &gv) + dot(&j, &gj)
    };
    let h = 2e-3f32;
    let fd: Vec<f64> = (0..69)
        .map(|q| {
            let (mut pp, mut pm) = (pose.clone(), pose.clone());
            pp[q] += h;
            pm[q] -= h;
            (loss(&pp) - loss(&pm)) / (f64::from(pp[q]) - f64::from(pm[q]))
        })
        .collect();
    let mut ws = Workspace::new();
    model.forward(&ForwardInput::new(1, &betas, Pose::Body(&pose)), &mut ws).unwrap();
    let g = model.vjp(&mut ws, Some(&gv), Some(&gj)).unwrap();
    assert_eq!(g.pose.len(), 72);
    assert_grad("f32 d body pose", &g.pose[3..], &fd, 2e-3);
}

#[test]
fn body_pose_equals_full_pose_with_zero_root() {
    let mut rng = StdRng::seed_from_u64(5);
    let model = BodyModel::new(random_model(&mut rng, 30, 10)).unwrap();
    let betas: Vec<f32> = (0..20).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let body: Vec<f32> = (0..138).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let mut full = Vec::new();
    for b in 0..2 {
        full.extend([0.0; 3]);
        full.extend_from_slice(&body[69 * b..69 * (b + 1)]);
    }
    let gv: Vec<f32> = (0..180).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let mut ws1 = Workspace::new();
    let mut ws2 = Workspace::new();
    let a = model
        .forward(&ForwardInput::new(2, &betas, Pose::Body(&body)), &mut ws1)
        .unwrap()
        .vertices
        .to_vec();
    let b = model
        .forward(&ForwardInput::new(2, &betas, Pose::Full(&full)), &mut ws2)
        .unwrap()
        .vertices
        .to_vec();
    assert_eq!(a, b);
    let ga = model.vjp(&mut ws1, Some(&gv), None).unwrap().pose.to_vec();
    let gb = model.vjp(&mut ws2, Some(&gv), None).unwrap().pose.to_vec();
    assert_eq!(ga, gb);
}

fn bad_input(r: Result<impl std::fmt::Debug, SmplError>) -> (&'static str, String) {
    match r {
        Err(SmplError::BadInput { argument, message }) => (argument, message),
        other => panic!("expected BadInput, got {other:?}"),
    }
}

#[test]
fn bad_inputs_give_typed_errors() {
    let mut rng = StdRng::seed_from_u64(6);
    let model = BodyModel::new(random_model(&mut rng, 20, 10)).unwrap();
    let mut ws = Workspace::new();
    let betas = [0.0f32; 20];
    let pose = [0.1f32; 144];

    // vjp before any forward pass
    assert_eq!(bad_input(model.vjp(&mut ws, None, None).map(|g| g.batch)).0, "workspace");

    let e = bad_input(
        model.forward(&ForwardInput::new(2, &betas[..19], Pose::Full(&pose)), &mut ws).map(|_| ()),
    );
    assert_eq!(e.0, "betas");
    assert!(e.1.contains("20") && e.1.contains("19"), "{}", e.1);
    let e = bad_input(
        model.forward(&ForwardInput::new(2, &betas, Pose::Body(&pose)), &mut ws).map(|_| ()),
    );
    assert_eq!(e.0, "pose");
    let mut nan_pose = pose;
    nan_pose[77] = f32::NAN;
    let e = bad_input(
        model.forward(&ForwardInput::new(2, &betas, Pose::Full(&nan_pose)), &mut ws).map(|_| ()),
    );
    assert_eq!(e.0, "pose");
    assert!(e.1.contains("sample 1") && e.1.contains("NaN"), "{}", e.1);
    let mut inf_betas = betas;
    inf_betas[3] = f32::INFINITY;
    let e = bad_input(
        model.forward(&ForwardInput::new(2, &inf_betas, Pose::Full(&pose)), &mut ws).map(|_| ()),
    );
    assert_eq!(e.0, "betas");
    let e = bad_input(
        model
            .forward(
                &ForwardInput::new(2, &betas, Pose::Full(&pose)).with_transl(&[0.0; 5]),
                &mut ws,
            )
            .map(|_| ()),
    );
    assert_eq!(e.0, "transl");
    let e = bad_input(
        model
            .forward(
                &ForwardInput::new(2, &betas, Pose::Full(&pose)).with_transl(&[
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    f32::NAN,
                    0.0,
                ]),
                &mut ws,
            )
            .map(|_| ()),
    );
    assert_eq!(e.0, "transl");

    model.forward(&ForwardInput::new(2, &betas, Pose::Full(&pose)), &mut ws).unwrap();
    let e = bad_input(model.vjp(&mut ws, Some(&[0.0; 119]), None).map(|g| g.batch));
    assert_eq!(e.0, "grad_vertices");
    let e = bad_input(model.vjp(&mut ws, None, Some(&[0.0; 24 * 3])).map(|g| g.batch));
    assert_eq!(e.0, "grad_joints");
    let mut nan_gv = [0.0f32; 120];
    nan_gv[0] = f32::NAN;
    assert_eq!(
        bad_input(model.vjp(&mut ws, Some(&nan_gv), None).map(|g| g.batch)).0,
        "grad_vertices"
    );
    // Errors leave the forward state usable.
    assert!(model.vjp(&mut ws, Some(&[0.0; 120]), None).is_ok());

    // A workspace filled by another model is refused.
    let other = BodyModel::new(random_model(&mut rng, 20, 10)).unwrap();
    assert_eq!(bad_input(other.vjp(&mut ws, None, None).map(|g| g.batch)).0, "workspace");

    // Extra keypoints past the vertices.
    let e = bad_input(model.clone().with_extra_keypoints(&[3, 20]).map(|m| m.num_vertices()));
    assert_eq!(e.0, "extra_vertex_ids");

    // Batch 0 is an empty batch, not an error.
    let out = model.forward(&ForwardInput::new(0, &[], Pose::Body(&[])), &mut ws).unwrap();
    assert!(out.vertices.is_empty());
}

#[test]
fn omitted_upstream_gradients_are_zero() {
    let mut rng = StdRng::seed_from_u64(8);
    let nv = 33;
    let model = BodyModel::new(random_model(&mut rng, nv, 10))
        .unwrap()
        .with_extra_keypoints(&[4, 9, 4])
        .unwrap();
    let nj = model.num_output_joints();
    let betas: Vec<f32> = (0..20).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let pose: Vec<f32> = (0..144).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let gj: Vec<f32> = (0..2 * nj * 3).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let zeros_v = vec![0.0f32; 2 * nv * 3];
    let zeros_j = vec![0.0f32; 2 * nj * 3];
    let mut ws = Workspace::new();
    model.forward(&ForwardInput::new(2, &betas, Pose::Full(&pose)), &mut ws).unwrap();
    let a = model.vjp(&mut ws, None, Some(&gj)).unwrap().pose.to_vec();
    let b = model.vjp(&mut ws, Some(&zeros_v), Some(&gj)).unwrap().pose.to_vec();
    assert_eq!(a, b);
    assert!(a.iter().any(|&x| x != 0.0));
    let g = model.vjp(&mut ws, None, None).unwrap();
    assert!(g.pose.iter().chain(g.betas).chain(g.transl).all(|&x| x == 0.0));
    let c = model.vjp(&mut ws, Some(&zeros_v), Some(&zeros_j)).unwrap();
    assert!(c.pose.iter().all(|&x| x == 0.0));
}
