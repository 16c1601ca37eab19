//! WGSL specialised to one segment block's per-neighbour weights, for `shaders/attend_neighbours.wgsl`
//! (one invocation per neighbour). The weights become literals of the code (hexadecimal, so each
//! is the exact f32 of the file): on a software adapter a literal costs nothing, while a
//! per-invocation load from a buffer costs more than the multiply-adds that use it. Generates:
//!
//! - per neighbour: n_j from its inputs in the anchor frame (docs/model.md step 3): the two
//!   lane-point MLPs, the categorical embeddings, the aggregation LayerNorm, ReLU, Linear and
//!   LayerNorm, in the order the tiled kernel sums them; then the per-head logits `kq_h . n_j`
//!   and one online-softmax step of the invocation's running sums;
//! - around the loop: the anchor's query values in, and the invocations' sums merged.

use crate::error::{Error, Result};
use crate::model::{HIDDEN, LayerNorm, Linear, Mlp, SegmentBlock};

/// vec4 values per row of H features.
const QUADS: usize = HIDDEN / 4;
const COMPONENTS: [&str; 4] = ["x", "y", "z", "w"];

/// An exact WGSL f32 literal of `v` (hexadecimal), or an error for a value that is not finite.
fn literal(v: f32, what: &str) -> Result<String> {
    if !v.is_finite() {
        return Err(Error::Device(format!(
            "weight {what} is {v}: the specialised kernel needs finite weights"
        )));
    }
    if v == 0.0 {
        return Ok(if v.is_sign_negative() {
            "-0.0f"
        } else {
            "0.0f"
        }
        .into());
    }
    let bits = v.to_bits();
    let sign = if bits >> 31 == 1 { "-" } else { "" };
    let exponent = ((bits >> 23) & 0xff) as i32;
    let mantissa = (bits & 0x7f_ffff) << 1; // 24 bits: six hex digits
    Ok(if exponent == 0 {
        format!("{sign}0x0.{mantissa:06x}p-126f")
    } else {
        format!("{sign}0x1.{mantissa:06x}p{}f", exponent - 127)
    })
}

/// `vec4<f32>(v[0..4])` as literals.
fn quad(v: &[f32], what: &str) -> Result<String> {
    let parts: Result<Vec<String>> = v.iter().map(|&x| literal(x, what)).collect();
    Ok(format!("vec4<f32>({})", parts?.join(", ")))
}

/// Column quad `o4` of input `i` of a row-major Linear: W[4 o4 + c][i], c = 0..4.
fn column(l: &Linear, i: usize, o4: usize, what: &str) -> Result<String> {
    let v: Vec<f32> = (0..4)
        .map(|c| l.weight[(4 * o4 + c) * l.inputs + i])
        .collect();
    quad(&v, what)
}

fn check_shape(l: &Linear, inputs: usize, what: &str) -> Result<()> {
    if l.inputs != inputs || l.outputs != HIDDEN || l.weight.len() != inputs * HIDDEN {
        return Err(Error::Device(format!(
            "{what} is {}x{}; the specialised kernel needs {HIDDEN}x{inputs}",
            l.outputs, l.inputs
        )));
    }
    Ok(())
}

/// Builds the code into one string; every `emit_*` appends statements.
struct Code {
    s: String,
}

impl Code {
    fn line(&mut self, text: &str) {
        self.s.push_str("    ");
        self.s.push_str(text);
        self.s.push('\n');
    }

    /// `let {out}{o4} = ReLU(LayerNorm(W f + b))` of a 2-input layer, `f` a vec2 expression.
    fn first_layer(&mut self, m: &Mlp, f: &str, out: &str, what: &str) -> Result<()> {
        check_shape(&m.first, 2, what)?;
        for o4 in 0..QUADS {
            let b = quad(&m.first.bias[4 * o4..4 * o4 + 4], what)?;
            let w0 = column(&m.first, 0, o4, what)?;
            let w1 = column(&m.first, 1, o4, what)?;
            self.line(&format!(
                "let {out}_pre{o4} = fma(vec4<f32>({f}.y), {w1}, fma(vec4<f32>({f}.x), {w0}, {b}));"
            ));
        }
        self.layer_norm(&format!("{out}_pre"), &format!("{out}_ln"), &m.norm, what)?;
        for o4 in 0..QUADS {
            self.line(&format!(
                "let {out}{o4} = max({out}_ln{o4}, vec4<f32>(0.0));"
            ));
        }
        Ok(())
    }

    /// `let {out}{i} = LayerNorm({x}0..{x}15)` (biased variance, the tiled kernel's order).
    fn layer_norm(&mut self, x: &str, out: &str, n: &LayerNorm, what: &str) -> Result<()> {
        let sum: Vec<String> = (0..QUADS).map(|i| format!("dot({x}{i}, one)")).collect();
        self.line(&format!("let {out}_mean = ({}) / 64.0;", sum.join(" + ")));
        for i in 0..QUADS {
            self.line(&format!("let {out}_d{i} = {x}{i} - vec4<f32>({out}_mean);"));
        }
        let sq: Vec<String> = (0..QUADS)
            .map(|i| format!("dot({out}_d{i}, {out}_d{i})"))
            .collect();
        self.line(&format!(
            "let {out}_inv = inverseSqrt(({}) / 64.0 + LN_EPS);",
            sq.join(" + ")
        ));
        for i in 0..QUADS {
            let g = quad(&n.weight[4 * i..4 * i + 4], what)?;
            let b = quad(&n.bias[4 * i..4 * i + 4], what)?;
            self.line(&format!(
                "let {out}{i} = fma({out}_d{i} * {out}_inv, {g}, {b});"
            ));
        }
        Ok(())
    }

    /// `var {acc}{o4} += W {x}` over the 64 inputs, in input order (the accumulators exist).
    fn product(&mut self, l: &Linear, x: &str, acc: &str, what: &str) -> Result<()> {
        check_shape(l, HIDDEN, what)?;
        for o4 in 0..QUADS {
            for i in 0..HIDDEN {
                let w = column(l, i, o4, what)?;
                self.line(&format!(
                    "{acc}{o4} = fma(vec4<f32>({x}{}.{}), {w}, {acc}{o4});",
                    i / 4,
                    COMPONENTS[i % 4]
                ));
            }
        }
        Ok(())
    }
}

/// Row `r` of a `[rows, H]` table as quad `o4`.
fn table_quad(table: &[f32], r: usize, o4: usize, what: &str) -> Result<String> {
    let at = r * HIDDEN + 4 * o4;
    table
        .get(at..at + 4)
        .ok_or_else(|| Error::Device(format!("{what} has fewer than {} rows", r + 1)))
        .and_then(|v| quad(v, what))
}

/// The code specialised to one segment block, in three parts that attend_neighbours.wgsl's `main`
/// takes at its marker lines, so that every running value is a plain local (a register or a
/// spill slot), never an array or a pointer the compiler might keep in memory.
#[derive(Debug)]
pub struct NeighbourCode {
    /// Before the neighbour loop: the anchor's folded keys `kq{a}` and base `base{i}` read into
    /// values, the running sums `fmax{h}`, `fsum{h}`, `acc{a}` declared.
    pub before: String,
    /// One neighbour (`f0`, `f1`, `flags` and `live` in scope): `encode_neighbour`, the
    /// per-head logits and one online-softmax step.
    pub step: String,
    /// After the loop, with neighbours found: the invocations' sums merged by subgroup
    /// operations into nbar (`per_head` in workgroup memory, written by invocation 0).
    pub merge: String,
}

/// The specialised code for `block` with `heads` attention heads (H / heads channels each).
pub fn neighbour_code(block: &SegmentBlock, heads: usize) -> Result<NeighbourCode> {
    let q = QUADS;
    let mut before = Code { s: String::new() };
    for a in 0..heads * q {
        before.line(&format!("let kq{a} = folded_key[{a}];"));
    }
    for i in 0..q {
        before.line(&format!("let base{i} = base[{i}];"));
    }
    for h in 0..heads {
        before.line(&format!("var fmax{h} = NEG_BIG;"));
        before.line(&format!("var fsum{h} = 0.0;"));
    }
    for a in 0..heads * q {
        before.line(&format!("var acc{a} = vec4<f32>(0.0);"));
    }

    let mut c = Code { s: String::new() };
    c.line("let one = vec4<f32>(1.0);");
    c.line("let is_int = (flags & 1u) == 1u;");
    c.line("let turn = (flags >> 1u) & 3u;");
    c.line("let is_tc = ((flags >> 3u) & 1u) == 1u;");
    let [m0, m1, _] = &block.input_mlps;
    c.first_layer(m0, "f0", "h0", "lane_embed.module_list.0")?;
    // z starts as base + (e_int + e_turn) + e_tc, as the tiled kernel's flag combinations.
    for o4 in 0..q {
        let (i0, i1) = (
            table_quad(&block.intersection_embed, 0, o4, "is_intersection_embed")?,
            table_quad(&block.intersection_embed, 1, o4, "is_intersection_embed")?,
        );
        let t: Vec<String> = (0..3)
            .map(|r| table_quad(&block.turn_direction_embed, r, o4, "turn_direction_embed"))
            .collect::<Result<_>>()?;
        let (c0, c1) = (
            table_quad(&block.traffic_control_embed, 0, o4, "traffic_control_embed")?,
            table_quad(&block.traffic_control_embed, 1, o4, "traffic_control_embed")?,
        );
        c.line(&format!(
            "var z{o4} = base{o4} + ((select({i0}, {i1}, is_int) + select(select({t0}, {t1}, turn == 1u), {t2}, turn == 2u)) + select({c0}, {c1}, is_tc));",
            t0 = t[0],
            t1 = t[1],
            t2 = t[2],
        ));
    }
    c.product(&m0.second, "h0", "z", "lane_embed.module_list.0")?;
    c.first_layer(m1, "f1", "h1", "lane_embed.module_list.1")?;
    c.product(&m1.second, "h1", "z", "lane_embed.module_list.1")?;
    c.layer_norm("z", "za", &block.aggr_norm_in, "lane_embed.aggr_embed.0")?;
    for o4 in 0..q {
        c.line(&format!("let zr{o4} = max(za{o4}, vec4<f32>(0.0));"));
    }
    check_shape(&block.aggr_linear, HIDDEN, "lane_embed.aggr_embed.2")?;
    for o4 in 0..q {
        let b = quad(
            &block.aggr_linear.bias[4 * o4..4 * o4 + 4],
            "lane_embed.aggr_embed.2",
        )?;
        c.line(&format!("var y{o4} = {b};"));
    }
    c.product(&block.aggr_linear, "zr", "y", "lane_embed.aggr_embed.2")?;
    c.layer_norm("y", "n", &block.aggr_norm_out, "lane_embed.aggr_embed.3")?;
    // Logits and one online-softmax step per head.
    for h in 0..heads {
        let terms: Vec<String> = (0..q)
            .map(|i| format!("dot(kq{}, n{i})", h * q + i))
            .collect();
        c.line(&format!(
            "let l{h} = select(NEG_BIG, {}, live);",
            terms.join(" + ")
        ));
        c.line(&format!("let max{h} = max(fmax{h}, l{h});"));
        c.line(&format!("let fix{h} = exp(fmax{h} - max{h});"));
        c.line(&format!(
            "let p{h} = select(0.0, exp(l{h} - max{h}), live);"
        ));
        c.line(&format!("fmax{h} = max{h};"));
        c.line(&format!("fsum{h} = fsum{h} * fix{h} + p{h};"));
        for i in 0..q {
            let a = h * q + i;
            c.line(&format!(
                "acc{a} = fma(vec4<f32>(p{h}), n{i}, acc{a} * fix{h});"
            ));
        }
    }

    let mut merge = Code { s: String::new() };
    for h in 0..heads {
        merge.line(&format!("let top{h} = subgroupMax(fmax{h});"));
        merge.line(&format!("let scale{h} = exp(fmax{h} - top{h});"));
        merge.line(&format!(
            "let weight_sum{h} = subgroupAdd(fsum{h} * scale{h});"
        ));
        for i in 0..q {
            let a = h * q + i;
            merge.line(&format!(
                "let nbar{a} = subgroupAdd(acc{a} * scale{h}) / weight_sum{h};"
            ));
        }
    }
    merge.line("if (lid == 0u) {");
    for a in 0..heads * q {
        merge.line(&format!("    per_head[{a}] = nbar{a};"));
    }
    merge.line("}");
    Ok(NeighbourCode {
        before: before.s,
        step: c.s,
        merge: merge.s,
    })
}

/// `template` with its marker lines `// @before`, `// @step` and `// @merge` replaced by the
/// code's parts; an error if a marker is missing.
pub fn splice(template: &str, code: &NeighbourCode) -> Result<String> {
    let mut out = String::with_capacity(template.len() + code.step.len() * 2);
    let mut seen = [false; 3];
    for line in template.lines() {
        match line.trim() {
            "// @before" => {
                out.push_str(&code.before);
                seen[0] = true;
            }
            "// @step" => {
                out.push_str(&code.step);
                seen[1] = true;
            }
            "// @merge" => {
                out.push_str(&code.merge);
                seen[2] = true;
            }
            _ => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    if seen.iter().all(|&s| s) {
        Ok(out)
    } else {
        Err(Error::Device(
            "attend_neighbours.wgsl lacks one of its // @before, @step, @merge markers".into(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literals_are_exact() {
        for v in [
            1.0f32,
            -0.1,
            3.4028235e38,
            1e-40,
            f32::MIN_POSITIVE,
            0.75,
            -2.5e-7,
        ] {
            let text = literal(v, "t").unwrap();
            let body = text.trim_end_matches('f');
            let (sign, rest) = match body.strip_prefix('-') {
                Some(r) => (-1.0f64, r),
                None => (1.0, body),
            };
            let rest = rest.strip_prefix("0x").unwrap();
            let (mantissa, exponent) = rest.split_once('p').unwrap();
            let (lead, frac) = mantissa.split_once('.').unwrap();
            let m = lead.parse::<f64>().unwrap()
                + u32::from_str_radix(frac, 16).unwrap() as f64 / 16f64.powi(6);
            let back = (sign * m * 2f64.powi(exponent.parse().unwrap())) as f32;
            assert_eq!(back.to_bits(), v.to_bits(), "{v} -> {text}");
        }
        assert_eq!(literal(0.0, "t").unwrap(), "0.0f");
        assert!(
            literal(f32::NAN, "lin")
                .unwrap_err()
                .to_string()
                .contains("lin")
        );
    }

    #[test]
    fn splice_fills_every_marker_and_names_a_missing_one() {
        let code = NeighbourCode {
            before: "B\n".into(),
            step: "S\n".into(),
            merge: "M\n".into(),
        };
        let out = splice("a\n  // @before\nb\n    // @step\n// @merge\nc", &code).unwrap();
        assert_eq!(out, "a\nB\nb\nS\nM\nc\n");
        let err = splice("a\n// @before\n// @merge\n", &code).unwrap_err();
        assert!(err.to_string().contains("@step"), "{err}");
    }

    #[test]
    fn code_has_one_multiply_add_per_weight_and_rejects_a_bad_shape() {
        let weights = crate::model::Weights::zeros(crate::model::ModelConfig::for_tests(30, 2));
        let code = neighbour_code(&weights.blocks[0], 8).unwrap();
        // Three 64 x 64 products as vec4 multiply-adds, plus the two 2-input layers.
        let products = code.step.matches("fma(vec4<f32>(h0").count()
            + code.step.matches("fma(vec4<f32>(h1").count()
            + code.step.matches("fma(vec4<f32>(zr").count();
        assert_eq!(products, 3 * 64 * 16);
        assert_eq!(code.before.matches("let kq").count(), 8 * 16);
        let mut bad = weights.blocks[0].clone();
        bad.aggr_linear.inputs = 32;
        let err = neighbour_code(&bad, 8).unwrap_err();
        assert!(err.to_string().contains("aggr_embed.2"), "{err}");
    }
}
