//! The arm's four XL-320s as a Dynamixel Protocol 2.0 bus on a pseudo-terminal: the servo
//! driver opens the pty slave and cannot tell the servos are simulated.
//!
//! Each emulated servo keeps a control-table image (addresses 0..=52, XL-320 layout and
//! defaults); the present position / speed / load (37..=42), moving (49) and hardware error
//! status (50) are refreshed from the world just before a read, and writes of torque enable
//! (24) and goal position (30) go to the world. An unplugged servo
//! (`World::read_servo(i) == None`) stays silent and ignores writes.
//!
//! # What is emulated
//!
//! - PING (unicast, and broadcast: every servo answers in ascending ID order), READ, WRITE,
//!   REG_WRITE / ACTION, REBOOT and FACTORY_RESET (both reset the RAM area: torque off, goal =
//!   present position), SYNC_READ and SYNC_WRITE (broadcast ID only; a sync packet sent to a
//!   single ID is ignored). Broadcast READ / WRITE get no status packet, as on the real bus.
//! - Status error numbers: Access (0x07) for a read or write beyond the table, a write to a
//!   read-only or undefined address or into the middle of an item, or an EEPROM write while
//!   torque is on; Data Length (0x05) for a zero-length read or a write shorter than the item it
//!   ends in; Data Range (0x04) for a value outside the item's range; Instruction (0x02) for an
//!   unsupported instruction or ACTION without REG_WRITE; Result Fail (0x01) for malformed
//!   parameters. The alert bit (0x80) is set while the servo reports a hardware error.
//! - Status Return Level (17): 0 answers PING only, 1 also READ / SYNC_READ, 2 everything.
//! - Writing ID (3) moves the servo to its new ID. Baud rate and return delay are stored but
//!   have no effect (a pty has no bit timing).
//! - Packets with a bad CRC are dropped silently (a real servo cannot trust the ID in them).
//!
//! # Sync read with a missing servo
//!
//! On the real bus each device in a SYNC_READ list sends its status packet after it has seen
//! the status packet of the device listed before it. ROBOTIS (DynamixelSDK issue #364): "each
//! device responds in the order of the ID contained in the instruction packet. Therefore, if
//! one device does not respond in the middle, all IDs do not respond after that." The emulator
//! does the same: it answers in list order and stops at the first listed ID that does not
//! answer (unplugged, or no such servo on this bus). A listed ID that answers with an error
//! status still passes the turn on. A duplicate ID answers once.
//!
//! # Bus noise
//!
//! [`ServoBusEmulator::set_noise`] puts garbage on the line, from a generator seeded from the
//! run's seed (its own stream of it: see [`NOISE_STREAM`]):
//! bursts of 1..=8 random bytes at random idle moments (on average one every 4 ms of world
//! time; one burst in eight starts with a fake `FF FF FD 00` header), one reply in 25 has a
//! byte flipped or inserted, and one instruction in 50 is lost as if its CRC had failed. At most
//! about 2 kB/s of noise: enough to exercise resynchronisation and retries, not to jam the bus.
//!
//! `poll` never blocks: the pty master is non-blocking, and what the slave side cannot take yet
//! waits in a bounded output queue (dropped, and counted, when that is full).

use std::io;
use std::os::fd::AsRawFd;

use quadpipe_shared::msg::SERVO_COUNT;
use quadpipe_shared::proto::dynamixel::{
    encode_status, DecodeError, ErrorNumber, Packet, PingInfo, Request, StatusError, StreamDecoder, SyncRead,
    SyncWrite, BROADCAST_ID,
};
use quadpipe_shared::proto::xl320::{
    self, Area, Register, CONTROL_TABLE_LEN, MODEL_NUMBER, REG_GOAL_POSITION, REG_HARDWARE_ERROR_STATUS, REG_ID,
    REG_MOVING, REG_PRESENT_LOAD, REG_PRESENT_POSITION, REG_PRESENT_SPEED, REG_REGISTERED, REG_STATUS_RETURN_LEVEL,
    REG_TORQUE_ENABLE,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serialport::TTYPort;

use crate::world::{ServoReadback, World};

/// The firmware version the emulated servos report (address 2 and the PING answer).
pub const FIRMWARE_VERSION: u8 = 22;
/// The noise generator's ChaCha stream of the run's seed; the world draws from stream 0 of the
/// same seed. A separate stream because the emulator's draws depend on bus traffic and wall-clock
/// timing: drawing from the world's generator would make the world's draws depend on the bus.
/// Both stay fixed by the one seed, and the world's sequence is the same with or without noise.
const NOISE_STREAM: u64 = 0x0051_2030_0000_0320;
/// The seed [`ServoBusEmulator::new`] uses: `quadpipe-sim --seed`'s default.
pub const DEFAULT_SEED: u64 = 1;
/// Bytes taken from the pty per read.
const READ_CHUNK: usize = 256;
/// Reads per poll, so that a flood cannot hold the simulator's loop.
const MAX_READS_PER_POLL: usize = 16;
/// Replies (and noise) waiting for the pty to take them.
const OUT_CAPACITY: usize = 4096;
/// The longest status packet: a read of the whole table, worst-case stuffing.
const REPLY_CAPACITY: usize = quadpipe_shared::proto::dynamixel::max_encoded_len(CONTROL_TABLE_LEN + 1);

/// What the emulator has seen and sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    /// Bytes read from the line.
    pub bytes_in: u64,
    /// Complete, CRC-valid packets received (for any ID, including status packets).
    pub packets_in: u64,
    /// Status packets sent.
    pub replies_out: u64,
    /// Received packets whose CRC did not match (including instructions lost to noise).
    pub crc_errors: u64,
    /// Received bytes that were not part of a valid packet.
    pub garbage_bytes: u64,
    /// Noise bytes put on the line (bursts and inserted bytes).
    pub noise_bytes: u64,
    /// Replies damaged by noise.
    pub corrupted_replies: u64,
    /// Output bytes dropped because the pty would not take them.
    pub dropped_bytes: u64,
}

/// The emulated XL-320 bus. See the module documentation.
pub struct ServoBusEmulator {
    port: TTYPort,
    decoder: StreamDecoder,
    bus: Bus,
}

/// Everything but the decoder, so packets borrowed from the decoder can be handled.
struct Bus {
    servos: [Servo; SERVO_COUNT],
    out: OutQueue,
    noise: Noise,
    stats: EmulatorStats,
    lost_instructions: u64,
}

impl ServoBusEmulator {
    /// [`Self::seeded`] with [`DEFAULT_SEED`].
    pub fn new(port: TTYPort, ids: [u8; SERVO_COUNT]) -> io::Result<Self> {
        Self::seeded(port, ids, DEFAULT_SEED)
    }

    /// `port` is the pty master; `ids` the Dynamixel ids of world servos 0..3; `seed` the run's
    /// seed, which fixes the bus noise.
    pub fn seeded(port: TTYPort, ids: [u8; SERVO_COUNT], seed: u64) -> io::Result<Self> {
        set_nonblocking(port.as_raw_fd())?;
        Ok(Self {
            port,
            decoder: StreamDecoder::new(),
            bus: Bus {
                servos: ids.map(Servo::new),
                out: OutQueue::new(),
                noise: Noise::new(seed),
                stats: EmulatorStats::default(),
                lost_instructions: 0,
            },
        })
    }

    /// Reads what has arrived and answers every complete instruction packet from the world's
    /// state.
    pub fn poll(&mut self, world: &mut World) {
        let fd = self.port.as_raw_fd();
        self.bus.flush(fd);
        self.bus.idle_noise(world.now_ns());
        let mut chunk = [0u8; READ_CHUNK];
        for _ in 0..MAX_READS_PER_POLL {
            let n = match read_nonblocking(fd, &mut chunk) {
                Some(n) if n > 0 => n,
                _ => break,
            };
            self.bus.stats.bytes_in += n as u64;
            let bus = &mut self.bus;
            self.decoder.feed_all(chunk.get(..n).unwrap_or_default(), |packet| bus.on_packet(world, &packet));
            self.bus.flush(fd);
        }
        self.bus.flush(fd);
    }

    /// Bus-noise fault: while on, garbage is put on the line (see the module documentation).
    pub fn set_noise(&mut self, on: bool) {
        self.bus.noise.on = on;
    }

    /// Packets in, replies out, CRC errors seen, noise bytes sent.
    pub fn stats(&self) -> EmulatorStats {
        let decoder = self.decoder.stats();
        EmulatorStats {
            crc_errors: decoder.crc_errors + self.bus.lost_instructions,
            garbage_bytes: decoder.garbage_bytes,
            ..self.bus.stats
        }
    }
}

impl Bus {
    fn on_packet(&mut self, world: &mut World, packet: &Packet<'_>) {
        self.stats.packets_in += 1;
        if packet.is_status() {
            return;
        }
        if self.noise.loses_instruction() {
            self.lost_instructions += 1;
            return;
        }
        let request = match packet.request() {
            Ok(request) => request,
            Err(error) => return self.refuse_malformed(world, packet.id, error),
        };
        let broadcast = packet.id == BROADCAST_ID;
        match request {
            Request::Ping if broadcast => self.broadcast_ping(world),
            Request::SyncRead(sync) if broadcast => self.sync_read(world, &sync),
            Request::SyncWrite(sync) if broadcast => self.sync_write(world, &sync),
            Request::SyncRead(_) | Request::SyncWrite(_) => {}
            _ if broadcast => {
                for i in 0..SERVO_COUNT {
                    self.execute(world, i, &request, false);
                }
            }
            _ => {
                if let Some(i) = self.servo_with_id(packet.id) {
                    self.execute(world, i, &request, true);
                }
            }
        }
    }

    /// Unsupported or malformed instructions sent to one of our servos get an error status.
    fn refuse_malformed(&mut self, world: &mut World, id: u8, error: DecodeError) {
        let Some(i) = self.servo_with_id(id) else {
            return;
        };
        let number = match error {
            DecodeError::UnsupportedInstruction(_) => ErrorNumber::Instruction,
            _ => ErrorNumber::ResultFail,
        };
        if self.plugged(world, i) && self.servo(i).return_level() >= 2 {
            self.reply(i, Err(number), &[]);
        }
    }

    fn servo_with_id(&self, id: u8) -> Option<usize> {
        self.servos.iter().position(|s| s.id() == id)
    }

    fn servo(&self, i: usize) -> &Servo {
        &self.servos[i.min(SERVO_COUNT - 1)]
    }

    /// Refreshes servo `i`'s present values from the world; false when it is unplugged.
    fn plugged(&mut self, world: &mut World, i: usize) -> bool {
        match (world.read_servo(i), self.servos.get_mut(i)) {
            (Some(readback), Some(servo)) => {
                servo.refresh(&readback);
                true
            }
            _ => false,
        }
    }

    fn broadcast_ping(&mut self, world: &mut World) {
        let mut order: [usize; SERVO_COUNT] = std::array::from_fn(|i| i);
        order.sort_by_key(|&i| self.servo(i).id());
        for i in order {
            if self.plugged(world, i) {
                self.reply_ping(i);
            }
        }
    }

    fn reply_ping(&mut self, i: usize) {
        let info = PingInfo { model_number: MODEL_NUMBER, firmware: FIRMWARE_VERSION };
        self.reply(i, Ok(()), &info.to_params());
    }

    /// One instruction addressed to servo `i` (individually, or by broadcast when `answer` is
    /// false).
    fn execute(&mut self, world: &mut World, i: usize, request: &Request<'_>, answer: bool) {
        if !self.plugged(world, i) {
            return;
        }
        let level = self.servo(i).return_level();
        match *request {
            Request::Ping => self.reply_ping(i),
            Request::Read { address, length } => {
                if answer && level >= 1 {
                    self.reply_read(i, address, length);
                }
            }
            Request::Write { address, data } => {
                let result = self.servos[i].write(world, i, address, data);
                if answer && level >= 2 {
                    self.reply(i, result, &[]);
                }
            }
            Request::RegWrite { address, data } => {
                let result = self.servos[i].register(address, data);
                if answer && level >= 2 {
                    self.reply(i, result, &[]);
                }
            }
            Request::Action => {
                let result = self.servos[i].action(world, i);
                if answer && level >= 2 {
                    self.reply(i, result, &[]);
                }
            }
            Request::Reboot => {
                if answer && level >= 2 {
                    self.reply(i, Ok(()), &[]);
                }
                self.servos[i].reset_ram(world, i);
            }
            Request::FactoryReset { option } => {
                // The e-Manual: a broadcast FACTORY_RESET with option 0xFF is not executed.
                if !answer && option == 0xFF {
                    return;
                }
                if answer && level >= 2 {
                    self.reply(i, Ok(()), &[]);
                }
                self.servos[i].factory_reset(world, i, option);
            }
            Request::SyncRead(_) | Request::SyncWrite(_) => {}
        }
    }

    fn reply_read(&mut self, i: usize, address: u16, length: u16) {
        let mut data = [0u8; CONTROL_TABLE_LEN];
        match self.servo(i).read(address, length, &mut data) {
            Ok(n) => self.reply(i, Ok(()), data.get(..n).unwrap_or_default()),
            Err(number) => self.reply(i, Err(number), &[]),
        }
    }

    /// Answers in list order and stops at the first listed ID that stays silent (see the
    /// module documentation).
    fn sync_read(&mut self, world: &mut World, sync: &SyncRead<'_>) {
        let mut answered = [false; SERVO_COUNT];
        for &id in sync.ids {
            let Some(i) = self.servo_with_id(id) else {
                return;
            };
            if answered[i] {
                continue;
            }
            if !self.plugged(world, i) || self.servo(i).return_level() < 1 {
                return;
            }
            answered[i] = true;
            self.reply_read(i, sync.address, sync.length);
        }
    }

    fn sync_write(&mut self, world: &mut World, sync: &SyncWrite<'_>) {
        for i in 0..SERVO_COUNT {
            let Some(data) = sync.data_for(self.servo(i).id()) else {
                continue;
            };
            if self.plugged(world, i) {
                // No status packet for a sync write: a refused write is simply not done.
                let _ = self.servos[i].write(world, i, sync.address, data);
            }
        }
    }

    fn reply(&mut self, i: usize, result: Result<(), ErrorNumber>, params: &[u8]) {
        let servo = self.servo(i);
        let error = StatusError::new(servo.alert(), result.err());
        let mut packet = [0u8; REPLY_CAPACITY];
        let Ok(n) = encode_status(servo.id(), error, params, &mut packet) else {
            return;
        };
        let packet = packet.get_mut(..n).unwrap_or_default();
        self.stats.replies_out += 1;
        match self.noise.corruption(packet.len()) {
            Some(Corruption::Flip { at, mask }) => {
                if let Some(byte) = packet.get_mut(at) {
                    *byte ^= mask;
                }
                self.stats.corrupted_replies += 1;
                self.push(packet);
            }
            Some(Corruption::Insert { at, byte }) => {
                let (head, tail) = packet.split_at(at.min(packet.len()));
                self.stats.corrupted_replies += 1;
                self.stats.noise_bytes += 1;
                self.push(head);
                self.push(&[byte]);
                self.push(tail);
            }
            None => self.push(packet),
        }
    }

    fn idle_noise(&mut self, now_ns: u64) {
        let mut burst = [0u8; Noise::MAX_BURST];
        let n = self.noise.idle_burst(now_ns, &mut burst);
        if n > 0 {
            self.stats.noise_bytes += n as u64;
            self.push(burst.get(..n).unwrap_or_default());
        }
    }

    fn push(&mut self, bytes: &[u8]) {
        self.stats.dropped_bytes += self.out.push(bytes) as u64;
    }

    fn flush(&mut self, fd: i32) {
        self.stats.dropped_bytes += self.out.flush(fd) as u64;
    }
}

// ---------------------------------------------------------------------------------------------
// One emulated servo: its control-table image
// ---------------------------------------------------------------------------------------------

/// A REG_WRITE waiting for ACTION.
#[derive(Clone, Copy)]
struct Registered {
    address: u16,
    len: usize,
    data: [u8; CONTROL_TABLE_LEN],
}

struct Servo {
    image: [u8; CONTROL_TABLE_LEN],
    registered: Option<Registered>,
    /// The goal register has been set from the world's present position.
    goal_synced: bool,
}

impl Servo {
    fn new(id: u8) -> Self {
        let mut image = default_image();
        put(&mut image, REG_ID, u16::from(id));
        // The world starts with torque on (World::new), so the image does too.
        put(&mut image, REG_TORQUE_ENABLE, 1);
        Self { image, registered: None, goal_synced: false }
    }

    fn id(&self) -> u8 {
        get(&self.image, REG_ID) as u8
    }

    fn return_level(&self) -> u16 {
        get(&self.image, REG_STATUS_RETURN_LEVEL)
    }

    fn alert(&self) -> bool {
        get(&self.image, REG_HARDWARE_ERROR_STATUS) != 0
    }

    fn refresh(&mut self, r: &ServoReadback) {
        put(&mut self.image, REG_PRESENT_POSITION, r.position);
        put(&mut self.image, REG_PRESENT_SPEED, xl320::encode_signed(r.speed));
        put(&mut self.image, REG_PRESENT_LOAD, xl320::encode_signed(r.load));
        put(&mut self.image, REG_MOVING, u16::from(r.moving));
        put(&mut self.image, REG_HARDWARE_ERROR_STATUS, u16::from(r.hardware_error));
        if !self.goal_synced {
            // The world's servos start with their goal where they are.
            put(&mut self.image, REG_GOAL_POSITION, r.position);
            self.goal_synced = true;
        }
    }

    fn read(&self, address: u16, length: u16, out: &mut [u8]) -> Result<usize, ErrorNumber> {
        if length == 0 {
            return Err(ErrorNumber::DataLength);
        }
        let start = usize::from(address);
        let end = start + usize::from(length);
        let src = self.image.get(start..end).ok_or(ErrorNumber::Access)?;
        let dst = out.get_mut(..src.len()).ok_or(ErrorNumber::Access)?;
        dst.copy_from_slice(src);
        Ok(src.len())
    }

    fn write(&mut self, world: &mut World, i: usize, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        check_write(&self.image, address, data)?;
        let start = usize::from(address);
        if let Some(dst) = self.image.get_mut(start..start + data.len()) {
            dst.copy_from_slice(data);
        }
        let covers = |r: Register| start <= usize::from(r.address) && usize::from(r.end()) <= start + data.len();
        if covers(REG_TORQUE_ENABLE) {
            world.set_servo_torque(i, get(&self.image, REG_TORQUE_ENABLE) != 0);
        }
        if covers(REG_GOAL_POSITION) {
            world.set_servo_goal(i, get(&self.image, REG_GOAL_POSITION));
            self.goal_synced = true;
        }
        Ok(())
    }

    fn register(&mut self, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        check_write(&self.image, address, data)?;
        let mut registered = Registered { address, len: data.len(), data: [0; CONTROL_TABLE_LEN] };
        if let Some(dst) = registered.data.get_mut(..data.len()) {
            dst.copy_from_slice(data);
        }
        self.registered = Some(registered);
        put(&mut self.image, REG_REGISTERED, 1);
        Ok(())
    }

    fn action(&mut self, world: &mut World, i: usize) -> Result<(), ErrorNumber> {
        let registered = self.registered.take().ok_or(ErrorNumber::Instruction)?;
        put(&mut self.image, REG_REGISTERED, 0);
        let data = registered.data.get(..registered.len).unwrap_or_default();
        self.write(world, i, registered.address, data)
    }

    /// Power-up state of the RAM area: torque off, goal where the servo is.
    fn reset_ram(&mut self, world: &mut World, i: usize) {
        let defaults = default_image();
        let ram = usize::from(REG_TORQUE_ENABLE.address);
        let keep = [REG_PRESENT_POSITION, REG_PRESENT_SPEED, REG_PRESENT_LOAD, REG_MOVING, REG_HARDWARE_ERROR_STATUS]
            .map(|r| (r, get(&self.image, r)));
        if let (Some(dst), Some(src)) = (self.image.get_mut(ram..), defaults.get(ram..)) {
            dst.copy_from_slice(src);
        }
        for (r, v) in keep {
            put(&mut self.image, r, v);
        }
        let present = get(&self.image, REG_PRESENT_POSITION);
        put(&mut self.image, REG_GOAL_POSITION, present);
        self.registered = None;
        world.set_servo_torque(i, false);
        world.set_servo_goal(i, present);
    }

    /// Options: 0xFF everything (ID back to 1), 0x01 all but the ID, 0x02 all but ID and baud.
    fn factory_reset(&mut self, world: &mut World, i: usize, option: u8) {
        let id = get(&self.image, REG_ID);
        let baud = get(&self.image, xl320::REG_BAUD_RATE);
        let eeprom = usize::from(REG_TORQUE_ENABLE.address);
        let defaults = default_image();
        if let (Some(dst), Some(src)) = (self.image.get_mut(..eeprom), defaults.get(..eeprom)) {
            dst.copy_from_slice(src);
        }
        if option == 0x01 || option == 0x02 {
            put(&mut self.image, REG_ID, id);
        }
        if option == 0x02 {
            put(&mut self.image, xl320::REG_BAUD_RATE, baud);
        }
        self.reset_ram(world, i);
    }
}

/// The XL-320's factory control table (e-Manual defaults), ID 1, torque off.
fn default_image() -> [u8; CONTROL_TABLE_LEN] {
    let mut image = [0u8; CONTROL_TABLE_LEN];
    let defaults: [(Register, u16); 19] = [
        (xl320::REG_MODEL_NUMBER, MODEL_NUMBER),
        (xl320::REG_FIRMWARE_VERSION, u16::from(FIRMWARE_VERSION)),
        (REG_ID, 1),
        (xl320::REG_BAUD_RATE, u16::from(xl320::BaudRate::B1M.register())),
        (xl320::REG_RETURN_DELAY_TIME, 250),
        (xl320::REG_CW_ANGLE_LIMIT, 0),
        (xl320::REG_CCW_ANGLE_LIMIT, xl320::POSITION_MAX),
        (xl320::REG_CONTROL_MODE, u16::from(xl320::CONTROL_MODE_JOINT)),
        (xl320::REG_TEMPERATURE_LIMIT, 65),
        (xl320::REG_MIN_VOLTAGE_LIMIT, 60),
        (xl320::REG_MAX_VOLTAGE_LIMIT, 90),
        (xl320::REG_MAX_TORQUE, 1023),
        (REG_STATUS_RETURN_LEVEL, 2),
        (xl320::REG_SHUTDOWN, 3),
        (xl320::REG_P_GAIN, 32),
        (xl320::REG_TORQUE_LIMIT, 1023),
        (xl320::REG_PRESENT_VOLTAGE, 74),
        (xl320::REG_PRESENT_TEMPERATURE, 30),
        (xl320::REG_PUNCH, 32),
    ];
    for (register, value) in defaults {
        put(&mut image, register, value);
    }
    image
}

/// The range a writable item accepts.
fn value_range(register: Register) -> (u16, u16) {
    match register.address {
        3 => (0, u16::from(quadpipe_shared::proto::dynamixel::MAX_DEVICE_ID)),
        4 => (0, 3),
        5 => (0, 254),
        11 => (1, 2),
        12 => (0, 150),
        13 | 14 => (50, 250),
        17 => (0, 2),
        18 => (0, 7),
        24 => (0, 1),
        25 => (0, 7),
        27..=29 => (0, 254),
        32 => (0, 2047),
        _ => (0, 1023),
    }
}

/// Checks a write of `data` at `address` item by item, without changing anything.
fn check_write(image: &[u8; CONTROL_TABLE_LEN], address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
    if data.is_empty() {
        return Err(ErrorNumber::DataLength);
    }
    let start = usize::from(address);
    let end = start + data.len();
    if end > CONTROL_TABLE_LEN {
        return Err(ErrorNumber::Access);
    }
    let torque_on = get(image, REG_TORQUE_ENABLE) != 0;
    let mut at = start;
    while at < end {
        let register = u16::try_from(at).ok().and_then(xl320::register_at).ok_or(ErrorNumber::Access)?;
        if !register.writable() || (register.area == Area::Eeprom && torque_on) {
            return Err(ErrorNumber::Access);
        }
        let item_end = usize::from(register.end());
        let bytes = data.get(at - start..item_end - start).ok_or(ErrorNumber::DataLength)?;
        let value = match *bytes {
            [lo] => u16::from(lo),
            [lo, hi] => u16::from_le_bytes([lo, hi]),
            _ => return Err(ErrorNumber::DataLength),
        };
        let (min, max) = value_range(register);
        if value < min || value > max {
            return Err(ErrorNumber::DataRange);
        }
        at = item_end;
    }
    Ok(())
}

fn get(image: &[u8; CONTROL_TABLE_LEN], register: Register) -> u16 {
    let at = usize::from(register.address);
    match (register.size, image.get(at), image.get(at + 1)) {
        (1, Some(&lo), _) => u16::from(lo),
        (2, Some(&lo), Some(&hi)) => u16::from_le_bytes([lo, hi]),
        _ => 0,
    }
}

fn put(image: &mut [u8; CONTROL_TABLE_LEN], register: Register, value: u16) {
    let at = usize::from(register.address);
    let bytes = value.to_le_bytes();
    let n = usize::from(register.size).min(2);
    if let (Some(dst), Some(src)) = (image.get_mut(at..at + n), bytes.get(..n)) {
        dst.copy_from_slice(src);
    }
}

// ---------------------------------------------------------------------------------------------
// Noise
// ---------------------------------------------------------------------------------------------

enum Corruption {
    Flip { at: usize, mask: u8 },
    Insert { at: usize, byte: u8 },
}

struct Noise {
    on: bool,
    rng: ChaCha8Rng,
    next_burst_ns: u64,
}

impl Noise {
    const MAX_BURST: usize = 16;
    /// Mean gap between idle bursts is (1 + 7) / 2 = 4 ms.
    const GAP_NS: (u64, u64) = (1_000_000, 7_000_000);
    const CORRUPT_ONE_IN: u32 = 25;
    const LOSE_ONE_IN: u32 = 50;
    const FAKE_HEADER_ONE_IN: u32 = 8;

    fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(NOISE_STREAM);
        Self { on: false, rng, next_burst_ns: 0 }
    }

    fn loses_instruction(&mut self) -> bool {
        self.on && self.rng.gen_ratio(1, Self::LOSE_ONE_IN)
    }

    fn corruption(&mut self, len: usize) -> Option<Corruption> {
        if !self.on || len == 0 || !self.rng.gen_ratio(1, Self::CORRUPT_ONE_IN) {
            return None;
        }
        let at = self.rng.gen_range(0..len);
        Some(if self.rng.gen() {
            Corruption::Flip { at, mask: self.rng.gen_range(1..=u8::MAX) }
        } else {
            Corruption::Insert { at, byte: self.rng.gen() }
        })
    }

    /// Fills `out` with a burst when one is due; returns its length.
    fn idle_burst(&mut self, now_ns: u64, out: &mut [u8; Self::MAX_BURST]) -> usize {
        if !self.on || now_ns < self.next_burst_ns {
            return 0;
        }
        let first = self.next_burst_ns == 0;
        self.next_burst_ns = now_ns + self.rng.gen_range(Self::GAP_NS.0..=Self::GAP_NS.1);
        if first {
            return 0;
        }
        let mut n = 0;
        if self.rng.gen_ratio(1, Self::FAKE_HEADER_ONE_IN) {
            let id = self.rng.gen_range(0..=quadpipe_shared::proto::dynamixel::MAX_DEVICE_ID);
            let len: u8 = self.rng.gen();
            for (slot, byte) in out.iter_mut().zip([0xFF, 0xFF, 0xFD, 0x00, id, len, 0]) {
                *slot = byte;
                n += 1;
            }
        }
        let random = self.rng.gen_range(1..=8);
        for slot in out.iter_mut().skip(n).take(random) {
            *slot = self.rng.gen();
            n += 1;
        }
        n
    }
}

// ---------------------------------------------------------------------------------------------
// The pty master
// ---------------------------------------------------------------------------------------------

/// Bytes for the line, in order, kept while the pty cannot take them.
struct OutQueue {
    buf: [u8; OUT_CAPACITY],
    start: usize,
    len: usize,
}

impl OutQueue {
    fn new() -> Self {
        Self { buf: [0; OUT_CAPACITY], start: 0, len: 0 }
    }

    /// Queues all of `bytes` or none; returns how many were dropped.
    fn push(&mut self, bytes: &[u8]) -> usize {
        if self.len + bytes.len() > OUT_CAPACITY {
            return bytes.len();
        }
        if self.start + self.len + bytes.len() > OUT_CAPACITY {
            self.buf.copy_within(self.start..self.start + self.len, 0);
            self.start = 0;
        }
        let at = self.start + self.len;
        if let Some(dst) = self.buf.get_mut(at..at + bytes.len()) {
            dst.copy_from_slice(bytes);
            self.len += bytes.len();
        }
        0
    }

    /// Writes what the pty takes; returns how many bytes were dropped because it failed.
    fn flush(&mut self, fd: i32) -> usize {
        while self.len > 0 {
            let pending = self.buf.get(self.start..self.start + self.len).unwrap_or_default();
            match write_nonblocking(fd, pending) {
                Ok(0) => break,
                Ok(n) => {
                    self.start += n;
                    self.len -= n;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(_) => {
                    // No slave open (EIO) or a broken pty: the bytes can never be delivered.
                    let dropped = self.len;
                    self.len = 0;
                    return dropped;
                }
            }
        }
        if self.len == 0 {
            self.start = 0;
        }
        0
    }
}

fn set_nonblocking(fd: i32) -> io::Result<()> {
    // SAFETY: fcntl on a descriptor we own; F_GETFL/F_SETFL take and return plain ints.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    if flags < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: as above.
    if unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// `None` when nothing is there (EAGAIN) or the line is down (EIO: no slave open).
fn read_nonblocking(fd: i32, buf: &mut [u8]) -> Option<usize> {
    loop {
        // SAFETY: `buf` is valid for `buf.len()` bytes of writes.
        let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
        if n >= 0 {
            return Some(n as usize);
        }
        if io::Error::last_os_error().kind() != io::ErrorKind::Interrupted {
            return None;
        }
    }
}

fn write_nonblocking(fd: i32, bytes: &[u8]) -> io::Result<usize> {
    // SAFETY: `bytes` is valid for `bytes.len()` bytes of reads.
    let n = unsafe { libc::write(fd, bytes.as_ptr().cast(), bytes.len()) };
    if n < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(n as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::WorldSetup;
    use quadpipe_shared::msg::Event;
    use quadpipe_shared::proto::dynamixel::{
        encode_packet, encode_ping, encode_read, encode_sync_read, encode_sync_write, encode_write, Instruction,
    };
    use quadpipe_shared::Config;
    use std::io::{Read, Write};
    use std::time::Duration;

    struct Rig {
        world: World,
        emulator: ServoBusEmulator,
        slave: TTYPort,
        decoder: StreamDecoder,
    }

    fn rig() -> Rig {
        let cfg = Config::load_default().expect("shipped config");
        let world_cfg = cfg.load_world().expect("standard world");
        let world = World::new(&WorldSetup {
            world: &world_cfg,
            arm: &cfg.arm,
            servo: &cfg.servo,
            rc: &cfg.rc,
            mocap_ids: [cfg.mocap.quad_id, cfg.mocap.pickup_id, cfg.mocap.dropoff_id],
            mission: Event::PickPlace,
            seed: 1,
        });
        let (master, mut slave) = TTYPort::pair().expect("pty pair");
        serialport::SerialPort::set_timeout(&mut slave, Duration::from_millis(20)).ok();
        Rig {
            world,
            emulator: ServoBusEmulator::new(master, cfg.servo.ids).expect("emulator"),
            slave,
            decoder: StreamDecoder::new(),
        }
    }

    /// (id, error byte, params) of a status packet.
    type Status = (u8, u8, Vec<u8>);

    impl Rig {
        /// Sends `packet`, polls, and collects the status packets that come back.
        fn exchange(&mut self, packet: &[u8]) -> Vec<Status> {
            self.slave.write_all(packet).expect("write");
            let mut got = Vec::new();
            for _ in 0..5 {
                std::thread::sleep(Duration::from_millis(1));
                self.emulator.poll(&mut self.world);
            }
            let mut buf = [0u8; 1024];
            while let Ok(n) = self.slave.read(&mut buf) {
                if n == 0 {
                    break;
                }
                self.decoder
                    .feed_all(&buf[..n], |p| got.push((p.id, p.error.map_or(0xEE, |e| e.0), p.params.to_vec())));
                serialport::SerialPort::set_timeout(&mut self.slave, Duration::from_millis(2)).ok();
            }
            got
        }
    }

    fn packet(f: impl FnOnce(&mut [u8]) -> usize) -> Vec<u8> {
        let mut out = [0u8; 512];
        let n = f(&mut out);
        out[..n].to_vec()
    }

    #[test]
    fn ping_answers_model_and_firmware() {
        let mut rig = rig();
        let got = rig.exchange(&packet(|o| encode_ping(3, o).unwrap()));
        assert_eq!(got, vec![(3, 0, vec![0x5E, 0x01, FIRMWARE_VERSION])]);
        let got = rig.exchange(&packet(|o| encode_ping(BROADCAST_ID, o).unwrap()));
        let ids: Vec<u8> = got.iter().map(|s| s.0).collect();
        assert_eq!(ids, vec![1, 2, 3, 4]);
        assert!(rig.exchange(&packet(|o| encode_ping(9, o).unwrap())).is_empty());
    }

    #[test]
    fn read_errors_carry_the_right_numbers() {
        let mut rig = rig();
        let got = rig.exchange(&packet(|o| encode_read(1, 0, 3, o).unwrap()));
        assert_eq!(got, vec![(1, 0, vec![0x5E, 0x01, FIRMWARE_VERSION])]);
        let got = rig.exchange(&packet(|o| encode_read(1, 50, 4, o).unwrap()));
        assert_eq!(got, vec![(1, ErrorNumber::Access as u8, vec![])]);
        let got = rig.exchange(&packet(|o| encode_read(1, 37, 0, o).unwrap()));
        assert_eq!(got, vec![(1, ErrorNumber::DataLength as u8, vec![])]);
        let got = rig.exchange(&packet(|o| encode_packet(1, Instruction::BULK_READ, &[], o).unwrap()));
        assert_eq!(got, vec![(1, ErrorNumber::Instruction as u8, vec![])]);
    }

    #[test]
    fn write_errors_carry_the_right_numbers_and_change_nothing() {
        let mut rig = rig();
        let refused = |rig: &mut Rig, address: u16, data: &[u8]| {
            let got = rig.exchange(&packet(|o| encode_write(2, address, data, o).unwrap()));
            got[0].1
        };
        assert_eq!(refused(&mut rig, 37, &[0, 1]), ErrorNumber::Access as u8);
        assert_eq!(refused(&mut rig, 31, &[1]), ErrorNumber::Access as u8);
        assert_eq!(refused(&mut rig, 30, &[1]), ErrorNumber::DataLength as u8);
        assert_eq!(refused(&mut rig, 30, &[0x00, 0x04]), ErrorNumber::DataRange as u8);
        assert_eq!(refused(&mut rig, 24, &[2]), ErrorNumber::DataRange as u8);
        // EEPROM is locked while torque is on.
        assert_eq!(refused(&mut rig, 3, &[9]), ErrorNumber::Access as u8);
        assert_eq!(refused(&mut rig, 24, &[0]), 0);
        assert_eq!(refused(&mut rig, 3, &[9]), 0);
        let got = rig.exchange(&packet(|o| encode_ping(9, o).unwrap()));
        assert_eq!(got.len(), 1, "servo 2 now answers as id 9");
    }

    #[test]
    fn writes_reach_the_world() {
        let mut rig = rig();
        let got = rig.exchange(&packet(|o| encode_write(1, 30, &700u16.to_le_bytes(), o).unwrap()));
        assert_eq!(got, vec![(1, 0, vec![])]);
        for _ in 0..2000 {
            rig.world.tick();
        }
        assert_eq!(rig.world.read_servo(0).unwrap().position, 700);
        let goals = [(1u8, 300u16.to_le_bytes()), (2, 400u16.to_le_bytes())];
        let got = rig.exchange(&packet(|o| encode_sync_write(30, &goals, o).unwrap()));
        assert!(got.is_empty(), "no status for a sync write");
        for _ in 0..2000 {
            rig.world.tick();
        }
        assert_eq!(rig.world.read_servo(0).unwrap().position, 300);
        assert_eq!(rig.world.read_servo(1).unwrap().position, 400);
    }

    #[test]
    fn sync_read_stops_at_the_first_silent_servo() {
        let mut rig = rig();
        let sync = packet(|o| encode_sync_read(37, 6, &[1, 2, 3, 4], o).unwrap());
        let got = rig.exchange(&sync);
        assert_eq!(got.iter().map(|s| s.0).collect::<Vec<_>>(), vec![1, 2, 3, 4]);
        assert!(got.iter().all(|s| s.2.len() == 6));
        rig.world.faults_mut().unplug_only(Some(1));
        let got = rig.exchange(&sync);
        assert_eq!(got.iter().map(|s| s.0).collect::<Vec<_>>(), vec![1]);
        let got = rig.exchange(&packet(|o| encode_sync_read(37, 6, &[1, 3, 4, 2], o).unwrap()));
        assert_eq!(got.iter().map(|s| s.0).collect::<Vec<_>>(), vec![1, 3, 4]);
    }

    #[test]
    fn hardware_error_sets_the_alert_bit() {
        let mut rig = rig();
        rig.world.faults_mut().servo_hardware_error = Some((2, 0x01));
        let got = rig.exchange(&packet(|o| encode_read(3, 49, 2, o).unwrap()));
        assert_eq!(got, vec![(3, 0x80, vec![0, 0x01])]);
    }

    #[test]
    fn noise_is_bounded_and_counted() {
        let mut rig = rig();
        rig.emulator.set_noise(true);
        for _ in 0..1000 {
            rig.world.tick();
            rig.emulator.poll(&mut rig.world);
        }
        let noise = rig.emulator.stats().noise_bytes;
        // One second of world time: about 250 bursts of at most 15 bytes.
        assert!((100..=4000).contains(&noise), "{noise} noise bytes");
    }

    /// Two seconds of noise at 1 kHz polling, with a reply and an instruction each millisecond.
    fn noise_sequence(seed: u64) -> Vec<u8> {
        let mut noise = Noise::new(seed);
        noise.on = true;
        let mut drawn = Vec::new();
        let mut burst = [0u8; Noise::MAX_BURST];
        for ms in 0..2000u64 {
            let n = noise.idle_burst(crate::world::START_NS + ms * 1_000_000, &mut burst);
            drawn.extend_from_slice(&burst[..n]);
            drawn.push(noise.loses_instruction() as u8);
            match noise.corruption(20) {
                Some(Corruption::Flip { at, mask }) => drawn.extend([1, at as u8, mask]),
                Some(Corruption::Insert { at, byte }) => drawn.extend([2, at as u8, byte]),
                None => drawn.push(0),
            }
        }
        drawn
    }

    #[test]
    fn noise_is_fixed_by_the_run_seed() {
        assert_eq!(noise_sequence(1), noise_sequence(1));
        assert_eq!(noise_sequence(7), noise_sequence(7));
        assert_ne!(noise_sequence(1), noise_sequence(2));
        assert_ne!(noise_sequence(0), noise_sequence(u64::MAX));
    }

    #[test]
    fn noise_is_not_the_worlds_stream() {
        for seed in [0, 1, 42] {
            let mut noise = Noise::new(seed);
            let mut world_stream = ChaCha8Rng::seed_from_u64(seed);
            let ours: [u64; 4] = std::array::from_fn(|_| noise.rng.gen());
            let worlds: [u64; 4] = std::array::from_fn(|_| world_stream.gen());
            assert_ne!(ours, worlds, "seed {seed}");
        }
    }

    #[test]
    fn emulators_with_the_same_seed_make_the_same_noise() {
        let noise_bytes = |seed: u64| {
            let mut rig = rig();
            let (master, slave) = TTYPort::pair().expect("pty pair");
            let ids = Config::load_default().expect("shipped config").servo.ids;
            rig.emulator = ServoBusEmulator::seeded(master, ids, seed).expect("emulator");
            rig.slave = slave;
            rig.emulator.set_noise(true);
            for _ in 0..1000 {
                rig.world.tick();
                rig.emulator.poll(&mut rig.world);
            }
            rig.emulator.stats().noise_bytes
        };
        assert_eq!(noise_bytes(3), noise_bytes(3));
        let counts: Vec<u64> = (1..=4).map(noise_bytes).collect();
        assert!(counts.windows(2).any(|w| w[0] != w[1]), "different seeds, different noise: {counts:?}");
    }
}
