//! Every line of the recorded GRBL 1.1h ground truth gets exactly the recorded answer.

use isomill_sim::MachineConfig;

use crate::common::{crate_dir, is_response, Driver};

struct Case {
    line: String,
    reply: Vec<String>,
    after: Vec<String>,
}

fn split_cell(s: &str) -> Vec<String> {
    let s = s.trim();
    if s.is_empty() {
        return Vec::new();
    }
    s.split(" / ").map(|p| p.trim().to_string()).collect()
}

fn load() -> (Vec<String>, Vec<Case>) {
    let text =
        std::fs::read_to_string(crate_dir().join("tests/data/grbl-ground-truth.md")).unwrap();
    let mut settings = Vec::new();
    let mut in_code = false;
    let mut cases = Vec::new();
    for l in text.lines() {
        if l.starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            settings.push(l.to_string());
            continue;
        }
        let Some(rest) = l.strip_prefix("| `") else {
            continue;
        };
        // | `"line"` (note) | reply | after |
        let end = rest.find("` ").or_else(|| rest.find("`|")).unwrap();
        let json = &rest[..end];
        let line: String = serde_json::from_str(json).unwrap();
        let cells: Vec<&str> = rest[end..].split('|').collect();
        cases.push(Case {
            line,
            reply: split_cell(cells[1]),
            after: split_cell(cells[2]),
        });
    }
    (settings, cases)
}

#[test]
fn every_recorded_line_is_answered_exactly() {
    let (settings, cases) = load();
    assert!(cases.len() == 47, "parsed only {} cases", cases.len());
    let mut failures = Vec::new();
    for c in &cases {
        let mut d = Driver::new(MachineConfig::default());
        let reply = d.exchange(&c.line, 60.0);
        let after = d.run(0.25, 0.005);
        if reply != c.reply || after != c.after {
            failures.push(format!(
                "{:?}: got {:?} / {:?}, want {:?} / {:?}",
                c.line, reply, after, c.reply, c.after
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} mismatches:\n{}",
        failures.len(),
        failures.join("\n")
    );
    // The `$$` listing.
    let mut d = Driver::new(MachineConfig::default());
    let got = d.exchange("$$", 1.0);
    assert_eq!(got, settings);
    assert!(is_response(got.last().unwrap()));
}

/// One scenario of `tests/data/grbl-sequences.md`.
struct Sequence {
    title: String,
    steps: Vec<String>,
}

fn load_sequences() -> Vec<Sequence> {
    let text = std::fs::read_to_string(crate_dir().join("tests/data/grbl-sequences.md")).unwrap();
    let mut out = Vec::new();
    let mut title = String::new();
    let mut block: Option<Vec<String>> = None;
    for l in text.lines() {
        if let Some(t) = l.strip_prefix("## ") {
            title = t.to_string();
        } else if l == "```text" {
            block = Some(Vec::new());
        } else if l == "```" {
            if let Some(steps) = block.take() {
                out.push(Sequence {
                    title: title.clone(),
                    steps,
                });
            }
        } else if let Some(b) = &mut block {
            b.push(l.to_string());
        }
    }
    out
}

/// Run one scenario; the first step that does not hold, with what was seen.
fn run_sequence(seq: &Sequence) -> Result<(), String> {
    let mut cfg = MachineConfig::default();
    let mut steps = seq.steps.iter().peekable();
    while let Some(s) = steps.peek() {
        let Some(letters) = s.strip_prefix("options ") else {
            break;
        };
        cfg.options = letters.parse().map_err(|e| format!("{e}"))?;
        steps.next();
    }
    let mut d = Driver::new(cfg);
    let mut seen: std::collections::VecDeque<String> = d.lines().into();
    let mut last = String::new();
    for (i, step) in steps.enumerate() {
        let fail = |why: String| Err(format!("step {} `{step}`: {why}", i + 1));
        let (op, arg) = step.split_once(' ').unwrap_or((step.as_str(), ""));
        match op {
            ">" => seen.extend(d.send(format!("{arg}\n").as_bytes())),
            "rt" => {
                let bytes: Vec<u8> = arg
                    .split_whitespace()
                    .map(|h| u8::from_str_radix(h, 16).unwrap())
                    .collect();
                seen.extend(d.send(&bytes));
            }
            "wait" => seen.extend(d.run(arg.parse::<f64>().unwrap(), 0.005)),
            "pins" => {
                let pins: isomill_sim::Pins = arg.parse().unwrap();
                d.m.set_pins(pins, d.t);
                seen.extend(d.lines());
            }
            "<" | "<^" => {
                let end = d.t + 5.0;
                while seen.is_empty() && d.t < end {
                    seen.extend(d.run(0.005, 0.005));
                }
                let Some(l) = seen.pop_front() else {
                    return fail("nothing came".into());
                };
                let ok = if op == "<" {
                    l == arg
                } else {
                    l.starts_with(arg)
                };
                if !ok {
                    return fail(format!("got {l:?}"));
                }
                last = l;
            }
            "has" if !last.contains(arg) => return fail(format!("in {last:?}")),
            "lacks" if last.contains(arg) => return fail(format!("in {last:?}")),
            "has" | "lacks" => {}
            "none" if !seen.is_empty() => return fail(format!("got {seen:?}")),
            "none" => {}
            _ => return fail("unknown step".into()),
        }
    }
    Ok(())
}

/// Run the scenario whose title starts with `number` (e.g. `"2a."`).
fn scenario(number: &str) {
    let seqs = load_sequences();
    let seq = seqs
        .iter()
        .find(|s| s.title.starts_with(&format!("{number} ")))
        .unwrap_or_else(|| panic!("no scenario {number}"));
    if let Err(e) = run_sequence(seq) {
        panic!("{}: {e}", seq.title);
    }
}

#[test]
fn seq_1_no_line_is_parsed_in_a_feed_hold() {
    scenario("1.");
}
#[test]
fn seq_2a_jog_cancel_stops_after_the_prepared_segments() {
    scenario("2a.");
}
#[test]
fn seq_2b_feed_hold_stops_after_the_prepared_segments() {
    scenario("2b.");
}
#[test]
fn seq_3_spindle_stop_override_drops_a_and_restores() {
    scenario("3.");
}
#[test]
fn seq_4_spindle_and_coolant_changes_report_ov_and_a_next() {
    scenario("4.");
}
#[test]
fn seq_5a_default_build_has_no_mist() {
    scenario("5a.");
}
#[test]
fn seq_5b_mist_build_option() {
    scenario("5b.");
}
#[test]
fn seq_6_bytes_in_the_pause_after_alarm_3_are_lost() {
    scenario("6.");
}
#[test]
fn seq_7_offset_write_waits_for_the_motion() {
    scenario("7.");
}
#[test]
fn seq_8a_door_byte_stops_and_resumes() {
    scenario("8a.");
}
#[test]
fn seq_8b_door_switch_blocks_resume_while_open() {
    scenario("8b.");
}
#[test]
fn seq_9_pn_field_follows_pins_and_inversion() {
    scenario("9.");
}
#[test]
fn seq_10_positions_in_whole_steps() {
    scenario("10.");
}
#[test]
fn seq_11_jog_without_axis_words_goes_to_zero() {
    scenario("11.");
}

#[test]
fn sequences_answer_as_the_firmware() {
    let seqs = load_sequences();
    assert_eq!(seqs.len(), 14, "scenarios parsed");
    let failures: Vec<String> = seqs
        .iter()
        .filter_map(|s| run_sequence(s).err().map(|e| format!("{}: {e}", s.title)))
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} scenarios differ:\n{}",
        failures.len(),
        seqs.len(),
        failures.join("\n")
    );
}
