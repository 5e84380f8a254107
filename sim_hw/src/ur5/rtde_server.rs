//! The RTDE side of the simulated controller: one thread per connection answering requests,
//! and a hub that sends data packages to the started connections.
//!
//! Like the real controller: one reply per request and nothing unsolicited before `S`; a
//! trailing comma in a name list is tolerated; the output recipe is id 1 and input recipes
//! are numbered 1..N per connection; an input another connection owns is `IN_USE`.

use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use drivers::rtde::names::input_field_type;
use drivers::rtde::package::{
    declared_len, split_list, write_header, HEADER_LEN, PROTOCOL_VERSION,
};
use drivers::rtde::{kind, Direction, FieldType, InputLayout, Package, RtdeError};
use drivers::urscript::protocol::IN_HEARTBEAT;

use super::fields::{out_field, value, OutField};
use super::robot::Robot;
use super::{tick, Clock, Shared};

/// The output recipe of one connection.
struct OutputRecipe {
    fields: Vec<(OutField, FieldType)>,
    decimation: u32,
}

struct Conn {
    id: u64,
    stream: TcpStream,
    output: Option<OutputRecipe>,
    started: bool,
    counter: u32,
    buf: Vec<u8>,
}

/// All RTDE connections of a simulator.
#[derive(Default)]
pub struct Hub {
    next_id: u64,
    conns: Vec<Conn>,
    /// Input name → the connection that set it up.
    owners: HashMap<String, u64>,
    /// Data packages sent in total.
    pub packages_sent: u64,
}

impl Hub {
    pub fn connection_count(&self) -> usize {
        self.conns.len()
    }

    fn add(&mut self, stream: TcpStream) -> u64 {
        self.next_id += 1;
        let id = self.next_id;
        self.conns.push(Conn {
            id,
            stream,
            output: None,
            started: false,
            counter: 0,
            buf: Vec::with_capacity(4096),
        });
        id
    }

    fn remove(&mut self, id: u64) {
        if let Some(i) = self.conns.iter().position(|c| c.id == id) {
            let c = self.conns.swap_remove(i);
            let _ = c.stream.shutdown(Shutdown::Both);
        }
        self.owners.retain(|_, owner| *owner != id);
    }

    fn conn(&mut self, id: u64) -> Option<&mut Conn> {
        self.conns.iter_mut().find(|c| c.id == id)
    }

    /// Closes every connection (fault injection and shutdown).
    pub fn drop_all(&mut self) {
        for c in self.conns.drain(..) {
            let _ = c.stream.shutdown(Shutdown::Both);
        }
        self.owners.clear();
    }

    /// Writes a reply to connection `id`; a failed write closes it.
    fn reply(&mut self, id: u64, p: &Package<'_>) {
        let mut buf = [0u8; 4096];
        let n = match p.encode(&mut buf) {
            Ok(n) => n,
            Err(e) => {
                log::error!("sim RTDE: cannot encode reply: {e}");
                return;
            }
        };
        let failed = match self.conn(id) {
            Some(c) => c.stream.write_all(&buf[..n]).is_err(),
            None => false,
        };
        if failed {
            self.remove(id);
        }
    }

    /// Sends this tick's data package to every started connection due at its frequency.
    pub fn broadcast(&mut self, robot: &Robot) {
        let mut dead = Vec::new();
        for c in &mut self.conns {
            let Some(out) = c.output.as_ref().filter(|_| c.started) else {
                continue;
            };
            c.counter = c.counter.wrapping_add(1);
            if c.counter % out.decimation != 0 {
                continue;
            }
            if encode_data(&mut c.buf, out, robot).is_err() || c.stream.write_all(&c.buf).is_err() {
                dead.push(c.id);
            } else {
                self.packages_sent += 1;
            }
        }
        for id in dead {
            self.remove(id);
        }
    }

    /// Sends the current state to one connection (lockstep's package 0 after `S`).
    fn send_now(&mut self, id: u64, robot: &Robot) {
        let Some(c) = self.conns.iter_mut().find(|c| c.id == id) else {
            return;
        };
        let Some(out) = c.output.as_ref() else { return };
        if encode_data(&mut c.buf, out, robot).is_err() || c.stream.write_all(&c.buf).is_err() {
            self.remove(id);
        } else {
            self.packages_sent += 1;
        }
    }
}

fn encode_data(buf: &mut Vec<u8>, out: &OutputRecipe, robot: &Robot) -> Result<(), RtdeError> {
    let len = HEADER_LEN + 1 + out.fields.iter().map(|(_, t)| t.size()).sum::<usize>();
    buf.clear();
    buf.resize(len, 0);
    write_header(buf, len, kind::DATA_PACKAGE)?;
    buf[HEADER_LEN] = 1;
    let mut at = HEADER_LEN + 1;
    for &(f, _) in &out.fields {
        at += value(robot, f).encode(&mut buf[at..])?;
    }
    Ok(())
}

/// What one connection has set up.
#[derive(Default)]
struct Session {
    inputs: Vec<(InputLayout, bool)>,
}

/// Serves one RTDE connection until it closes.
pub(crate) fn serve(shared: Arc<Shared>, stream: TcpStream) {
    let _ = stream.set_nodelay(true);
    let _ = stream.set_write_timeout(Some(Duration::from_secs(2)));
    let Ok(writer) = stream.try_clone() else {
        return;
    };
    let id = shared.lock().rtde.add(writer);
    log::debug!("sim RTDE: connection {id} from {:?}", stream.peer_addr());
    let mut reader = stream;
    let mut buf = vec![0u8; 1 << 16];
    let mut session = Session::default();
    loop {
        match read_package(&mut reader, &mut buf) {
            Ok(n) => {
                if let Err(e) = handle(&shared, id, &mut session, &buf[..n]) {
                    log::warn!("sim RTDE: connection {id}: {e}");
                    break;
                }
            }
            Err(e) => {
                log::debug!("sim RTDE: connection {id} closed: {e}");
                break;
            }
        }
    }
    shared.lock().rtde.remove(id);
}

fn read_package(r: &mut TcpStream, buf: &mut [u8]) -> Result<usize, RtdeError> {
    r.read_exact(&mut buf[..HEADER_LEN])
        .map_err(|_| RtdeError::Disconnected)?;
    let n = declared_len(buf)?;
    r.read_exact(&mut buf[HEADER_LEN..n])
        .map_err(|_| RtdeError::Disconnected)?;
    Ok(n)
}

fn handle(shared: &Shared, id: u64, session: &mut Session, bytes: &[u8]) -> Result<(), RtdeError> {
    let p = Package::decode(bytes, Direction::ToController)?;
    let mut core = shared.lock();
    match p {
        Package::RequestProtocolVersion { version } => {
            let accepted = version == PROTOCOL_VERSION;
            core.rtde
                .reply(id, &Package::ProtocolVersionReply { accepted });
        }
        Package::GetControllerVersion => {
            core.rtde
                .reply(id, &Package::ControllerVersion(shared.model.version()));
        }
        Package::SetupOutputs { frequency, names } => {
            let mut types = String::new();
            let mut fields = Vec::new();
            let mut ok = true;
            for n in split_list(names) {
                if !types.is_empty() {
                    types.push(',');
                }
                match out_field(n) {
                    Some((f, t)) => {
                        fields.push((f, t));
                        types.push_str(t.name());
                    }
                    None => {
                        ok = false;
                        types.push_str("NOT_FOUND");
                    }
                }
            }
            let max = shared.model.frequency();
            let freq_ok = frequency > 0.0 && frequency <= max;
            let recipe_id = if ok && freq_ok && !fields.is_empty() {
                1
            } else {
                0
            };
            if recipe_id == 1 {
                let decimation = (max / frequency).round().max(1.0) as u32;
                if let Some(c) = core.rtde.conn(id) {
                    c.output = Some(OutputRecipe { fields, decimation });
                }
            }
            core.rtde.reply(
                id,
                &Package::SetupOutputsReply {
                    recipe_id,
                    types: &types,
                },
            );
        }
        Package::SetupInputs { names } => {
            let mut types = String::new();
            let mut ok = true;
            let mut layout = Vec::new();
            for n in split_list(names) {
                if !types.is_empty() {
                    types.push(',');
                }
                let owner = core.rtde.owners.get(n).copied();
                match input_field_type(n) {
                    None => {
                        ok = false;
                        types.push_str("NOT_FOUND");
                    }
                    Some(_) if owner.is_some_and(|o| o != id) => {
                        ok = false;
                        types.push_str("IN_USE");
                    }
                    Some(t) => {
                        types.push_str(t.name());
                        layout.push((n, t));
                    }
                }
            }
            let recipe_id = if ok && !layout.is_empty() {
                let next = session.inputs.len() + 1;
                u8::try_from(next).unwrap_or(0)
            } else {
                0
            };
            if recipe_id != 0 {
                for (n, _) in &layout {
                    core.rtde.owners.insert((*n).to_owned(), id);
                }
                let heartbeat_name = format!("input_int_register_{IN_HEARTBEAT}");
                let heartbeat = layout.iter().any(|(n, _)| *n == heartbeat_name);
                session.inputs.push((
                    InputLayout::new(recipe_id, layout.iter().copied()),
                    heartbeat,
                ));
            }
            core.rtde.reply(
                id,
                &Package::SetupInputsReply {
                    recipe_id,
                    types: &types,
                },
            );
        }
        Package::Start => {
            let accepted = match core.rtde.conn(id) {
                Some(c) if c.output.is_some() => {
                    c.started = true;
                    c.counter = 0;
                    true
                }
                _ => false,
            };
            core.rtde.reply(id, &Package::StartReply { accepted });
            if accepted && shared.clock == Clock::Lockstep {
                let super::Core { robot, rtde, .. } = &mut *core;
                rtde.send_now(id, robot);
            }
        }
        Package::Pause => {
            if let Some(c) = core.rtde.conn(id) {
                c.started = false;
            }
            core.rtde.reply(id, &Package::PauseReply { accepted: true });
        }
        Package::Data { recipe_id, payload } => {
            let idx = usize::from(recipe_id).checked_sub(1);
            let Some((layout, heartbeat)) = idx.and_then(|i| session.inputs.get(i)) else {
                return Err(RtdeError::UnexpectedRecipe(recipe_id));
            };
            let mut values = core.robot.inputs;
            layout.decode(payload, &mut values)?;
            core.robot.inputs = values;
            core.robot.apply_output_masks(&values);
            // Masks apply once: a later package without them changes nothing.
            core.robot.inputs.standard_digital_output_mask = 0;
            core.robot.inputs.configurable_digital_output_mask = 0;
            core.robot.inputs.tool_digital_output_mask = 0;
            core.robot.inputs.speed_slider_mask = 0;
            if *heartbeat {
                core.robot.heartbeat_seen();
            }
            core.robot.update_inputs();
            let started = core.rtde.conns.iter().any(|c| c.id == id && c.started);
            if shared.clock == Clock::Lockstep && started {
                tick(shared, &mut core);
            }
        }
        Package::TextMessage {
            message,
            source,
            level,
        } => {
            log::info!("sim RTDE: message from {source} ({level:?}): {message}");
        }
        other => {
            log::warn!(
                "sim RTDE: unexpected package {:?}",
                char::from(other.kind())
            );
        }
    }
    Ok(())
}
