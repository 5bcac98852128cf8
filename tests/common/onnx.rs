//! Tiny ONNX models written by the tests themselves (the protobuf wire format by hand: a few
//! messages of onnx.proto), so that decoders run through ONNX Runtime on known outputs.

/// One graph node: op type, inputs, outputs, integer-list and integer attributes.
pub struct Node {
    pub op: &'static str,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub ints: Vec<(&'static str, Vec<i64>)>,
    pub int: Vec<(&'static str, i64)>,
}

/// A node without attributes.
pub fn node(op: &'static str, inputs: &[&str], output: &str) -> Node {
    Node {
        op,
        inputs: inputs.iter().map(|s| s.to_string()).collect(),
        outputs: vec![output.to_string()],
        ints: vec![],
        int: vec![],
    }
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

fn key(field: u32, wire: u8, out: &mut Vec<u8>) {
    varint(((field as u64) << 3) | wire as u64, out);
}

fn int_field(field: u32, v: i64, out: &mut Vec<u8>) {
    key(field, 0, out);
    varint(v as u64, out);
}

fn bytes_field(field: u32, b: &[u8], out: &mut Vec<u8>) {
    key(field, 2, out);
    varint(b.len() as u64, out);
    out.extend_from_slice(b);
}

fn value_info(name: &str, shape: &[i64]) -> Vec<u8> {
    let mut dims = vec![];
    for &d in shape {
        let mut dim = vec![];
        if d < 0 {
            bytes_field(2, b"N", &mut dim); // a dynamic dimension
        } else {
            int_field(1, d, &mut dim);
        }
        bytes_field(1, &dim, &mut dims);
    }
    let mut tensor = vec![];
    int_field(1, 1, &mut tensor); // FLOAT
    bytes_field(2, &dims, &mut tensor);
    let mut ty = vec![];
    bytes_field(1, &tensor, &mut ty);
    let mut vi = vec![];
    bytes_field(1, name.as_bytes(), &mut vi);
    bytes_field(2, &ty, &mut vi);
    vi
}

/// A float initializer.
pub fn initializer(name: &str, dims: &[i64], values: &[f32]) -> Vec<u8> {
    let mut t = vec![];
    for &d in dims {
        int_field(1, d, &mut t);
    }
    int_field(2, 1, &mut t); // FLOAT
    bytes_field(8, name.as_bytes(), &mut t);
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    bytes_field(9, &raw, &mut t);
    t
}

/// A model (opset 13) with one float input and float outputs of the given shapes (a negative
/// dimension is dynamic).
pub fn model(
    input: (&str, &[i64]),
    outputs: &[(&str, &[i64])],
    nodes: &[Node],
    initializers: &[Vec<u8>],
) -> Vec<u8> {
    let mut g = vec![];
    for (i, n) in nodes.iter().enumerate() {
        let mut nb = vec![];
        for x in &n.inputs {
            bytes_field(1, x.as_bytes(), &mut nb);
        }
        for x in &n.outputs {
            bytes_field(2, x.as_bytes(), &mut nb);
        }
        bytes_field(3, format!("n{i}").as_bytes(), &mut nb);
        bytes_field(4, n.op.as_bytes(), &mut nb);
        for (name, vals) in &n.ints {
            let mut a = vec![];
            bytes_field(1, name.as_bytes(), &mut a);
            for v in vals {
                int_field(8, *v, &mut a);
            }
            int_field(20, 7, &mut a); // INTS
            bytes_field(5, &a, &mut nb);
        }
        for (name, v) in &n.int {
            let mut a = vec![];
            bytes_field(1, name.as_bytes(), &mut a);
            int_field(3, *v, &mut a);
            int_field(20, 2, &mut a); // INT
            bytes_field(5, &a, &mut nb);
        }
        bytes_field(1, &nb, &mut g);
    }
    bytes_field(2, b"test", &mut g);
    for t in initializers {
        bytes_field(5, t, &mut g);
    }
    bytes_field(11, &value_info(input.0, input.1), &mut g);
    for (name, shape) in outputs {
        bytes_field(12, &value_info(name, shape), &mut g);
    }
    let mut m = vec![];
    int_field(1, 7, &mut m); // ir_version
    bytes_field(2, b"ehm-gpu-tests", &mut m);
    bytes_field(7, &g, &mut m);
    let mut opset = vec![];
    bytes_field(1, b"", &mut opset);
    int_field(2, 13, &mut opset);
    bytes_field(8, &opset, &mut m);
    m
}

/// A model whose one output is the constant `values` of shape `output_shape` whatever its NCHW
/// image input (the input enters as 0 x its mean, so that the input is used): a stand-in for a
/// model whose outputs a test fixes.
pub fn fixed_output(input: (&str, &[i64]), output: (&str, &[i64]), values: &[f32]) -> Vec<u8> {
    let nodes = vec![
        Node {
            ints: vec![("axes", vec![1, 2, 3])],
            int: vec![("keepdims", 0)],
            ..node("ReduceMean", &[input.0], "m")
        },
        node("Mul", &["m", "zero"], "z"),
        node("Add", &["fixed", "z"], output.0),
    ];
    model(
        input,
        &[output],
        &nodes,
        &[
            initializer("zero", &[1], &[0.0]),
            initializer("fixed", output.1, values),
        ],
    )
}
