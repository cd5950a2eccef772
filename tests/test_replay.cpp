#include "calmon/replay.hpp"
#include "calmon/rotation.hpp"
#include "calmon/simulator.hpp"
#include "calmon/trajectory.hpp"

#include <gtest/gtest.h>

#include <sys/resource.h>

#include <csignal>

#include <array>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <memory>
#include <numbers>
#include <sstream>
#include <thread>

namespace calmon {
namespace {

namespace fs = std::filesystem;

fs::path temp_dir() {
  const fs::path d = fs::temp_directory_path() / ("calmon_test_replay_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const ReplayError& e) {
    return e.what();
  }
  return "";
}

TEST(Replay, TimeParsingIsExactToTheNanosecond) {
  EXPECT_EQ(parse_time_ns("1400000000.123456789"), 1'400'000'000'123'456'789);
  EXPECT_EQ(parse_time_ns("0.5"), 500'000'000);
  EXPECT_EQ(parse_time_ns("-0.000000001"), -1);
  EXPECT_EQ(parse_time_ns("12"), 12'000'000'000);
  EXPECT_EQ(parse_time_ns("1.0000000005"), 1'000'000'001);  // rounds on the tenth decimal
  EXPECT_EQ(parse_time_ns("1.5e3"), 1'500'000'000'000);
  EXPECT_FALSE(parse_time_ns("").has_value());
  EXPECT_FALSE(parse_time_ns("1.2.3").has_value());
  EXPECT_FALSE(parse_time_ns("abc").has_value());
  EXPECT_FALSE(parse_time_ns("99999999999999").has_value());
  EXPECT_EQ(format_time_s(1'400'000'000'000'000'001), "1400000000.000000001");
  EXPECT_EQ(format_time_s(-1), "-0.000000001");
}

TEST(Replay, CsvRoundTripKeepsTheData) {
  const fs::path d = temp_dir();
  const sim::SimulatedSortie s = sim::simulate(sim::seed_two_opposite_lines(50.0));
  write_ins_csv(d / "ins.csv", s.ins);
  write_returns_csv(d / "returns.csv", s.returns);
  const InsDefaults defaults{{1, 1, 1}, {1, 1, 1}};
  const auto ins = read_ins_csv(d / "ins.csv", defaults);
  const auto ret = read_returns_csv(d / "returns.csv");
  ASSERT_EQ(ins.size(), s.ins.size());
  ASSERT_EQ(ret.size(), s.returns.size());
  for (std::size_t i = 0; i < ins.size(); i += 101) {
    EXPECT_EQ(ins[i].time_ns, s.ins[i].time_ns);
    // 11 decimals of a degree are 1.1 micrometre; 1e-12 rad is 6 micrometre.
    EXPECT_NEAR(ins[i].position.latitude_rad, s.ins[i].position.latitude_rad, 1e-12);
    EXPECT_NEAR(ins[i].roll_rad, s.ins[i].roll_rad, 1e-9);  // 7 decimals of a degree
    EXPECT_NEAR(ins[i].sigma_position_m[2], s.ins[i].sigma_position_m[2], 1e-5);  // from the file
  }
  for (std::size_t i = 0; i < ret.size(); i += 37) {
    EXPECT_EQ(ret[i].time_ns, s.returns[i].time_ns);
    EXPECT_NEAR(ret[i].range_m, s.returns[i].range_m, 5e-5);
    EXPECT_EQ(ret[i].flags, s.returns[i].flags);
  }
  const std::int64_t offset = sbet_offset_ns(1'399'000'000.0);
  write_sbet(d / "ins.sbet", s.ins, offset);
  const auto sb = read_sbet(d / "ins.sbet", offset, defaults);
  ASSERT_EQ(sb.size(), s.ins.size());
  for (std::size_t i = 0; i < sb.size(); i += 97) {
    // A time of week below 1e6 s in a double, to the nanosecond: exact but for the double's 0.1 ns.
    EXPECT_LE(std::abs(sb[i].time_ns - s.ins[i].time_ns), 1) << i;
  }
  EXPECT_DOUBLE_EQ(sb[10].heading_rad, s.ins[10].heading_rad);
  fs::remove_all(d);
}

// The CSV library reads in blocks of 16 MB into a 48 MB buffer (32 MB at the first read, given
// huge pages by calmon's byte source): a file longer than the buffer, read whole and streamed
// twice, gives every row, with the rows across the blocks' edges intact. Rows of 1 KB (an extra
// column, ignored) make it 61 MB in 60,000 rows.
TEST(Replay, FilesLongerThanTheCsvReadersBufferAreReadWhole) {
  const fs::path d = temp_dir();
  constexpr int kRows = 60'000;
  {
    std::ofstream out(d / "r.csv");
    out << "time_s,range_m,scan_azimuth_deg,flags,note\n";
    const std::string note(1'000, 'x');
    for (int i = 0; i < kRows; ++i) out << i << ".5," << 400 + i % 97 << ".25," << i % 360 << ",1," << note << "\n";
  }
  ASSERT_GT(fs::file_size(d / "r.csv"), std::uintmax_t{48} << 20);
  auto check = [&](const std::vector<ReturnSample>& r) {
    ASSERT_EQ(r.size(), static_cast<std::size_t>(kRows));
    for (int i = 0; i < kRows; ++i) {
      ASSERT_EQ(r[i].time_ns, std::int64_t{i} * 1'000'000'000 + 500'000'000) << i;
      ASSERT_EQ(r[i].range_m, 400 + i % 97 + 0.25) << i;  // exact in binary
    }
  };
  check(read_returns_csv(d / "r.csv"));
  ReturnsCsvStream s(d / "r.csv", {});
  for (int pass = 0; pass < 2; ++pass) {
    s.rewind();
    std::vector<ReturnSample> all, chunk(7'777);
    for (std::size_t n; (n = s.read(chunk)) > 0;) all.insert(all.end(), chunk.begin(), chunk.begin() + static_cast<std::ptrdiff_t>(n));
    check(all);
  }
  fs::remove_all(d);
}

// The streams the streaming batch reads: each pass (after rewind) gives exactly what the readers
// give, through the prefetching thread too, and a bad row deep in the file is reported through it
// with the file, line and column, on every pass that reaches it.
TEST(Replay, StreamsReadTheSameOnEveryPassAndReportErrorsThroughThePrefetch) {
  const fs::path d = temp_dir();
  const sim::SimulatedSortie s = sim::simulate(sim::seed_one_dynamic_line(2000.0, 20.0));
  write_ins_csv(d / "ins.csv", s.ins);
  write_returns_csv(d / "returns.csv", s.returns);
  const std::int64_t offset = sbet_offset_ns(1'399'000'000.0);
  write_sbet(d / "ins.sbet", s.ins, offset);
  const InsDefaults defaults{{1, 1, 1}, {1, 1, 1}};
  TimeSelection sel;
  sel.from_ns = s.returns[1000].time_ns;
  sel.keep_every = 3;
  const auto ret = read_returns_csv(d / "returns.csv", sel);
  const auto ins = read_ins_csv(d / "ins.csv", defaults, sel.widened(1'000'000'000));
  const auto sbet = read_sbet(d / "ins.sbet", offset, defaults);
  ASSERT_GT(ret.size(), 10'000u);

  auto same_returns = [](const std::vector<ReturnSample>& a, const std::vector<ReturnSample>& b) {
    if (a.size() != b.size()) return false;
    for (std::size_t i = 0; i < a.size(); ++i) {
      if (a[i].time_ns != b[i].time_ns || a[i].range_m != b[i].range_m || a[i].scan_angle_rad != b[i].scan_angle_rad ||
          a[i].flags != b[i].flags) {
        return false;
      }
    }
    return true;
  };
  auto drain = [](auto& stream, auto sample, std::size_t chunk) {
    std::vector<decltype(sample)> out, buf(chunk);
    while (const std::size_t n = stream.read(buf)) out.insert(out.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
    return out;
  };
  ReturnsCsvStream file(d / "returns.csv", sel);
  PrefetchingReturnStream prefetch(file, 4096);
  InsCsvStream ins_stream(d / "ins.csv", defaults, sel.widened(1'000'000'000));
  SbetStream sbet_stream(d / "ins.sbet", offset, defaults);
  for (int pass = 0; pass < 3; ++pass) {
    SCOPED_TRACE(pass);
    if (pass > 0) {
      prefetch.rewind();
      ins_stream.rewind();
      sbet_stream.rewind();
    }
    EXPECT_TRUE(same_returns(drain(prefetch, ReturnSample{}, 4096), ret));
    EXPECT_EQ(prefetch.read(std::span<ReturnSample>()), 0u);  // stays at its end
    const auto i2 = drain(ins_stream, InsSample{}, 333);
    ASSERT_EQ(i2.size(), ins.size());
    EXPECT_EQ(i2.back().time_ns, ins.back().time_ns);
    EXPECT_EQ(i2[ins.size() / 2].position.latitude_rad, ins[ins.size() / 2].position.latitude_rad);
    const auto s2 = drain(sbet_stream, InsSample{}, 1000);
    ASSERT_EQ(s2.size(), sbet.size());
    EXPECT_EQ(s2.back().heading_rad, sbet.back().heading_rad);
  }
  // A rewind in the middle of a pass starts again from the first row.
  std::vector<ReturnSample> head(4096);
  prefetch.rewind();
  ASSERT_EQ(prefetch.read(head), 4096u);
  prefetch.rewind();
  EXPECT_TRUE(same_returns(drain(prefetch, ReturnSample{}, 4096), ret));
  // Read in parts smaller than its chunk (1000 does not divide 4096): the same rows, in order.
  prefetch.rewind();
  EXPECT_TRUE(same_returns(drain(prefetch, ReturnSample{}, 1000), ret));

  // A bad row near the end.
  {
    std::ifstream in(d / "returns.csv");
    std::ofstream out(d / "bad.csv");
    std::string line;
    for (std::size_t n = 0; std::getline(in, line); ++n) out << (n == 30'000 ? "1.5,abc,3,1" : line) << '\n';
  }
  ReturnsCsvStream bad_file(d / "bad.csv");
  PrefetchingReturnStream bad(bad_file, 1024);
  for (int pass = 0; pass < 2; ++pass) {
    if (pass > 0) bad.rewind();
    try {
      drain(bad, ReturnSample{}, 1024);
      FAIL() << "no error";
    } catch (const ReplayError& e) {
      EXPECT_NE(std::string(e.what()).find("bad.csv:30001: column 'range_m'"), std::string::npos) << e.what();
    }
  }
  fs::remove_all(d);
}

// The streamed batch rewinds every stream before its first pass. A CSV stream that has read
// nothing since it was opened stays as it is (opening the file again would read its first 32 MB
// a second time; the file removed after construction shows that it is not opened again), and
// the prefetching stream starts reading only when asked (started at construction, it read a
// chunk, and a scratch copy below it wrote one, that the rewind threw away). A rewind after
// reading still opens the file again: with the file gone, that fails.
TEST(Replay, ARewindAtTheStartReadsNothingTwice) {
  const fs::path d = temp_dir();
  const sim::SimulatedSortie s = sim::simulate(sim::seed_one_dynamic_line(2000.0, 5.0));
  write_ins_csv(d / "ins.csv", s.ins);
  write_returns_csv(d / "returns.csv", s.returns);
  const InsDefaults defaults{{1, 1, 1}, {1, 1, 1}};
  const auto ret = read_returns_csv(d / "returns.csv");
  const auto ins = read_ins_csv(d / "ins.csv", defaults);
  ASSERT_GT(ret.size(), 5'000u);

  struct Counting final : ReturnStream {
    explicit Counting(ReturnStream& s) : inner(s) {}
    ReturnStream& inner;
    std::atomic<std::size_t> calls{0}, rows{0};
    void rewind() override { inner.rewind(); }
    std::size_t read(std::span<ReturnSample> out) override {
      ++calls;
      const std::size_t n = inner.read(out);
      rows += n;
      return n;
    }
  };
  ReturnsCsvStream file(d / "returns.csv");
  InsCsvStream ins_file(d / "ins.csv", defaults);
  Counting counting(file);
  PrefetchingReturnStream prefetch(counting, 1024);
  fs::remove(d / "returns.csv");
  fs::remove(d / "ins.csv");
  // Time enough for a reader started at construction to have read (it did within microseconds).
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(counting.calls.load(), 0u);
  prefetch.rewind();
  ins_file.rewind();
  std::vector<ReturnSample> buf(1024), got;
  while (const std::size_t n = prefetch.read(buf)) got.insert(got.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
  ASSERT_EQ(got.size(), ret.size());
  EXPECT_EQ(got.back().time_ns, ret.back().time_ns);
  EXPECT_EQ(got[ret.size() / 2].range_m, ret[ret.size() / 2].range_m);
  EXPECT_EQ(counting.rows.load(), ret.size());  // one pass read, nothing thrown away
  std::vector<InsSample> ibuf(333);
  std::size_t ins_rows = 0;
  while (const std::size_t n = ins_file.read(ibuf)) ins_rows += n;
  EXPECT_EQ(ins_rows, ins.size());
  // A rewind after reading opens the files again, at the next read (the files are gone now).
  prefetch.rewind();
  EXPECT_THROW(prefetch.read(buf), ReplayError);
  ins_file.rewind();
  EXPECT_THROW(ins_file.read(ibuf), ReplayError);
  fs::remove_all(d);
}

// A scratch copy that cannot be made (no such directory) or fails part-way through the first
// pass (200 kB of room: a file-size limit makes the writes fail as a full disk would) is given
// up with the reason, and every pass reads the source again and gives the same samples.
template <class Scratch, class MakeSource, class Drain, class Same>
void expect_scratch_given_up(const fs::path& d, MakeSource make_source, Drain drain, Same same, const std::string& what) {
  {
    auto file = make_source();
    Scratch scratch(*file, d / "missing");
    for (int pass = 0; pass < 2; ++pass) {
      if (pass > 0) scratch.rewind();
      EXPECT_TRUE(same(drain(scratch))) << what;
    }
    EXPECT_FALSE(scratch.complete());
    EXPECT_NE(scratch.problem().find("cannot create a scratch file in"), std::string::npos) << scratch.problem();
  }
  struct rlimit old {};
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &old), 0);
  const auto previous = std::signal(SIGXFSZ, SIG_IGN);
  struct rlimit small = old;
  small.rlim_cur = 200'000;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &small), 0);
  auto file = make_source();
  Scratch scratch(*file, d);
  std::vector<decltype(drain(scratch))> passes;
  for (int pass = 0; pass < 3; ++pass) {
    if (pass > 0) scratch.rewind();
    passes.push_back(drain(scratch));
  }
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &old), 0);
  std::signal(SIGXFSZ, previous);
  for (const auto& p : passes) EXPECT_TRUE(same(p)) << what;
  EXPECT_FALSE(scratch.complete());
  EXPECT_NE(scratch.problem().find("writing the scratch file failed after"), std::string::npos) << scratch.problem();
  EXPECT_NE(scratch.problem().find("reads the " + what + " again"), std::string::npos) << scratch.problem();
}

// The scratch copy of the first pass: later passes read it and give the same returns; where it
// cannot be made (no such directory) or written (a full disk: a file-size limit makes the writes
// fail part-way, as a full disk would), it is given up with the reason and every pass reads the
// CSV again, the same returns all the same.
TEST(Replay, ScratchCopyGivesTheSameReturnsAndIsGivenUpOnAFullDisk) {
  const fs::path d = temp_dir();
  const sim::SimulatedSortie s = sim::simulate(sim::seed_one_dynamic_line(2000.0, 20.0));
  write_returns_csv(d / "returns.csv", s.returns);
  const auto ret = read_returns_csv(d / "returns.csv");
  auto drain = [](ReturnStream& stream) {
    std::vector<ReturnSample> out, buf(5000);
    while (const std::size_t n = stream.read(buf)) out.insert(out.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
    return out;
  };
  auto same = [&](const std::vector<ReturnSample>& a) {
    if (a.size() != ret.size()) return false;
    for (std::size_t i = 0; i < a.size(); ++i) {
      if (a[i].time_ns != ret[i].time_ns || a[i].range_m != ret[i].range_m || a[i].scan_angle_rad != ret[i].scan_angle_rad ||
          a[i].flags != ret[i].flags) {
        return false;
      }
    }
    return true;
  };
  {
    ReturnsCsvStream file(d / "returns.csv");
    ScratchReturnStream scratch(file, d);
    PrefetchingReturnStream prefetch(scratch, 5000);
    for (int pass = 0; pass < 3; ++pass) {
      if (pass > 0) prefetch.rewind();
      EXPECT_TRUE(same(drain(prefetch))) << pass;
      EXPECT_TRUE(scratch.complete());
    }
    EXPECT_TRUE(scratch.problem().empty()) << scratch.problem();
    EXPECT_EQ(scratch.bytes(), ret.size() * sizeof(ReturnSample));
    // Unlinked at once: nothing in the directory but the CSV.
    EXPECT_EQ(std::distance(fs::directory_iterator(d), fs::directory_iterator()), 1);
  }
  {
    // A first pass cut short (two reads, then a rewind) is written again from the start: the
    // copy holds each return once, and the passes from it give the returns in order.
    ReturnsCsvStream file(d / "returns.csv");
    ScratchReturnStream scratch(file, d);
    std::vector<ReturnSample> buf(5000);
    ASSERT_EQ(scratch.read(buf), buf.size());
    ASSERT_EQ(scratch.read(buf), buf.size());
    EXPECT_FALSE(scratch.complete());
    scratch.rewind();
    EXPECT_TRUE(same(drain(scratch)));
    EXPECT_TRUE(scratch.complete());
    EXPECT_EQ(scratch.bytes(), ret.size() * sizeof(ReturnSample));
    scratch.rewind();
    EXPECT_TRUE(same(drain(scratch)));
    EXPECT_TRUE(scratch.problem().empty()) << scratch.problem();
  }
  expect_scratch_given_up<ScratchReturnStream>(
      d, [&] { return std::make_unique<ReturnsCsvStream>(d / "returns.csv"); }, drain, same, "returns");
  fs::remove_all(d);
}

// The INS solutions' scratch copy: every field of every solution comes back bit for bit on the
// later passes (104-byte records), nothing is left in the directory, and where the copy cannot
// be made (no such directory) or fails part-way (a file-size limit, as a full disk) every pass
// parses ins.csv again and gives the same solutions.
TEST(Replay, InsScratchCopyGivesTheSameSolutionsAndIsGivenUpOnAFullDisk) {
  const fs::path d = temp_dir();
  sim::SimulatedSortie s = sim::simulate(sim::seed_one_dynamic_line(2000.0, 60.0));
  write_ins_csv(d / "ins.csv", s.ins);
  const InsDefaults defaults{{1e-5, 2e-5, 3e-5}, {0.01, 0.02, 0.03}};
  const auto ins = read_ins_csv(d / "ins.csv", defaults);
  ASSERT_GT(ins.size(), 5'000u);
  auto drain = [](InsStream& stream) {
    std::vector<InsSample> out, buf(777);
    while (const std::size_t n = stream.read(buf)) out.insert(out.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
    return out;
  };
  auto same = [&](const std::vector<InsSample>& a) {
    if (a.size() != ins.size()) return false;
    for (std::size_t i = 0; i < a.size(); ++i) {
      const InsSample &x = a[i], &y = ins[i];
      if (x.time_ns != y.time_ns || x.position.latitude_rad != y.position.latitude_rad ||
          x.position.longitude_rad != y.position.longitude_rad || x.position.height_m != y.position.height_m ||
          x.roll_rad != y.roll_rad || x.pitch_rad != y.pitch_rad || x.heading_rad != y.heading_rad ||
          x.sigma_attitude_rad != y.sigma_attitude_rad || x.sigma_position_m != y.sigma_position_m) {
        return false;
      }
    }
    return true;
  };
  {
    InsCsvStream file(d / "ins.csv", defaults);
    ScratchInsStream scratch(file, d);
    for (int pass = 0; pass < 3; ++pass) {
      if (pass > 0) scratch.rewind();
      EXPECT_TRUE(same(drain(scratch))) << pass;
      EXPECT_TRUE(scratch.complete());
    }
    EXPECT_TRUE(scratch.problem().empty()) << scratch.problem();
    EXPECT_EQ(scratch.bytes(), ins.size() * 104);
    EXPECT_EQ(std::distance(fs::directory_iterator(d), fs::directory_iterator()), 1);
    // The copy is what later passes read: ins.csv gone, they still give every solution.
    fs::rename(d / "ins.csv", d / "moved.csv");
    scratch.rewind();
    EXPECT_TRUE(same(drain(scratch)));
    fs::rename(d / "moved.csv", d / "ins.csv");
  }
  expect_scratch_given_up<ScratchInsStream>(
      d, [&] { return std::make_unique<InsCsvStream>(d / "ins.csv", defaults); }, drain, same, "INS solutions");
  fs::remove_all(d);
}

// A time window and decimation: the rows kept are exactly those in the window (inclusive), every
// N-th of them, pings whole; rows outside are still checked (a bad one is an error).
TEST(Replay, TimeSelectionKeepsTheWindowDecimatedAndPingsWhole) {
  const fs::path d = temp_dir();
  {
    std::ofstream r(d / "r.csv");
    r << "time_s,range_m,scan_azimuth_deg,flags\n";
    for (int i = 0; i < 100; ++i) r << 1000 + i * 0.01 << ",500," << i << ",1\n";
    std::ofstream p(d / "p.csv");
    p << "time_s,ping,beam_angle_deg,range_m,flags\n";
    for (int k = 0; k < 10; ++k) {
      for (int b = -2; b <= 2; ++b) p << 2000 + k << ',' << k << ',' << b * 10 << ",50,1\n";
    }
  }
  TimeSelection sel;
  sel.from_ns = *parse_time_ns("1000.10");
  sel.to_ns = *parse_time_ns("1000.49");
  auto r = read_returns_csv(d / "r.csv", sel);
  ASSERT_EQ(r.size(), 40u);  // 1000.10 ... 1000.49
  EXPECT_EQ(r.front().time_ns, *parse_time_ns("1000.10"));
  EXPECT_EQ(r.back().time_ns, *parse_time_ns("1000.49"));
  sel.keep_every = 3;
  r = read_returns_csv(d / "r.csv", sel);
  ASSERT_EQ(r.size(), 14u);  // the 1st, 4th, ... of 40
  EXPECT_EQ(r[1].time_ns, *parse_time_ns("1000.13"));
  TimeSelection ps;
  ps.from_ns = *parse_time_ns("2002");
  ps.to_ns = *parse_time_ns("2007");
  ps.keep_every = 2;
  const PingsFile p = read_pings_csv(d / "p.csv", ps);
  ASSERT_EQ(p.beams.size(), 3u * 5u);  // pings 2, 4, 6 with their five beams each
  EXPECT_EQ(p.beams.front().time_ns, *parse_time_ns("2002"));
  EXPECT_EQ(p.beams.back().time_ns, *parse_time_ns("2006"));
  const TimeSelection w = ps.widened(500'000'000);
  EXPECT_EQ(w.from_ns, *parse_time_ns("2001.5"));
  EXPECT_EQ(w.keep_every, 1u);
  std::ofstream(d / "r.csv", std::ios::app) << "5000,-1,0,1\n";  // outside the window, still refused
  EXPECT_NE(error_of([&] { read_returns_csv(d / "r.csv", sel); }).find("column 'range_m'"), std::string::npos);
  fs::remove_all(d);
}

// SBET time of week plus the GPS week and an offset near 1e9 s, exactly: the old sum in double
// seconds rounded to 119 ns and the product in double nanoseconds to 256.
TEST(Replay, SbetTimeWithTheGpsWeekIsExactToTheNanosecond) {
  EXPECT_EQ(sbet_offset_ns(0.0, 2345), 2345LL * 604'800 * 1'000'000'000);
  EXPECT_EQ(sbet_offset_ns(1'234'567'890.0), 1'234'567'890'000'000'000LL);
  EXPECT_EQ(sbet_offset_ns(-18.0, 2345), 2345LL * 604'800 * 1'000'000'000 - 18'000'000'000LL);  // UTC-GPS leap seconds
  EXPECT_EQ(sbet_offset_ns(0.25), 250'000'000LL);
  const fs::path d = temp_dir();
  std::array<double, 17> rec{};
  rec[0] = 345'600.123456789;  // a time of week with nanoseconds
  rec[1] = 0.3;
  rec[2] = -1.4;
  rec[3] = 100.0;
  std::ofstream(d / "w.sbet", std::ios::binary).write(reinterpret_cast<const char*>(rec.data()), sizeof rec);
  const auto sb = read_sbet(d / "w.sbet", sbet_offset_ns(0.0, 2345), {});
  ASSERT_EQ(sb.size(), 1u);
  const std::int64_t expected = 2345LL * 604'800'000'000'000 + 345'600'123'456'789LL;
  EXPECT_LE(std::abs(sb[0].time_ns - expected), 1);  // the double holding 345600.123456789 s: 0.06 ns
  EXPECT_THROW(sbet_offset_ns(0.0, -1), ReplayError);
  fs::remove_all(d);
}

// smrmsg: field order and units as NOAA's sbet.py documents them (time of week, N/E/D position
// RMS m, N/E/D velocity RMS m/s, roll/pitch/heading RMS arc minutes). The file is written here:
// no independent smrmsg sample is in ../shared/data/real.
TEST(Replay, SmrmsgSigmasInArcMinutesReachTheInsSolutions) {
  const fs::path d = temp_dir();
  {
    std::ofstream out(d / "s.smrmsg", std::ios::binary);
    for (int k = 0; k < 3; ++k) {
      const std::array<double, 10> rec = {345'600.0 + k, 0.02 + 0.01 * k, 0.03, 0.05, 0.001, 0.001, 0.002,
                                          0.15, 0.15 + 0.01 * k, 0.3};  // arc minutes: 0.15' = 0.0025 deg
      out.write(reinterpret_cast<const char*>(rec.data()), sizeof rec);
    }
  }
  const std::int64_t week = sbet_offset_ns(0.0, 2345);
  const auto sig = read_smrmsg(d / "s.smrmsg", week);
  ASSERT_EQ(sig.size(), 3u);
  EXPECT_EQ(sig[1].time_ns, week + 345'601'000'000'000LL);
  const double arcmin = std::numbers::pi / (180.0 * 60.0);
  EXPECT_NEAR(sig[0].sigma_attitude_rad[0] / arcmin, 0.15, 1e-12);   // roll
  EXPECT_NEAR(sig[2].sigma_attitude_rad[1] / arcmin, 0.17, 1e-12);   // pitch
  EXPECT_NEAR(sig[0].sigma_attitude_rad[2] * 180.0 / std::numbers::pi, 0.005, 1e-12);  // 0.3' = 0.005 deg
  EXPECT_NEAR(sig[1].sigma_position_m[0], 0.03, 1e-12);
  EXPECT_NEAR(sig[1].sigma_position_m[2], 0.05, 1e-12);
  // Each INS solution takes the epoch at or before it.
  std::vector<InsSample> ins(4);
  for (int k = 0; k < 4; ++k) ins[static_cast<std::size_t>(k)].time_ns = week + 345'600'000'000'000LL + k * 700'000'000LL;
  EXPECT_EQ(apply_ins_sigmas(ins, sig), 0u);
  EXPECT_NEAR(ins[0].sigma_position_m[0], 0.02, 1e-12);  // t = 0.0 s
  EXPECT_NEAR(ins[1].sigma_position_m[0], 0.02, 1e-12);  // 0.7 s
  EXPECT_NEAR(ins[2].sigma_position_m[0], 0.03, 1e-12);  // 1.4 s
  EXPECT_NEAR(ins[3].sigma_position_m[0], 0.04, 1e-12);  // 2.1 s
  // Refused: a cut record, a negative RMS, time going back.
  {
    std::ofstream(d / "cut.smrmsg", std::ios::binary).write("0123456789", 10);
  }
  EXPECT_NE(error_of([&] { read_smrmsg(d / "cut.smrmsg", 0); }).find("truncated record"), std::string::npos);
  {
    std::array<double, 10> rec{};
    rec[0] = 1.0;
    rec[8] = -0.1;
    std::ofstream(d / "neg.smrmsg", std::ios::binary).write(reinterpret_cast<const char*>(rec.data()), sizeof rec);
  }
  EXPECT_NE(error_of([&] { read_smrmsg(d / "neg.smrmsg", 0); }).find("field 8"), std::string::npos);
  {
    std::ofstream out(d / "back.smrmsg", std::ios::binary);
    for (double t : {5.0, 4.0}) {
      std::array<double, 10> rec{};
      rec[0] = t;
      out.write(reinterpret_cast<const char*>(rec.data()), sizeof rec);
    }
  }
  EXPECT_NE(error_of([&] { read_smrmsg(d / "back.smrmsg", 0); }).find("does not increase"), std::string::npos);
  fs::remove_all(d);
}

TEST(Replay, ColumnsAreFoundByNameExtraColumnsAllowedSigmasOptional) {
  const fs::path d = temp_dir();
  std::ofstream(d / "r.csv") << "flags,extra,scan_azimuth_deg,time_s,range_m\n1,x,90,1.5,400.25\n";
  const auto r = read_returns_csv(d / "r.csv");
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0].time_ns, 1'500'000'000);
  EXPECT_DOUBLE_EQ(r[0].range_m, 400.25);
  EXPECT_NEAR(r[0].scan_angle_rad, std::numbers::pi / 2, 1e-15);
  std::ofstream(d / "i.csv") << "time_s,latitude_deg,longitude_deg,height_m,roll_deg,pitch_deg,heading_deg\n"
                                "1.0,10,20,30,1,2,3\n";
  const auto i = read_ins_csv(d / "i.csv", {{7, 8, 9}, {4, 5, 6}});
  ASSERT_EQ(i.size(), 1u);
  EXPECT_EQ(i[0].sigma_attitude_rad, Eigen::Vector3d(7, 8, 9));
  fs::remove_all(d);
}

TEST(Replay, BadInputNamesFileLineAndColumn) {
  const fs::path d = temp_dir();
  std::ofstream(d / "r.csv") << "time_s,range_m,scan_azimuth_deg,flags\n1,400,0,1\n2,4o0,0,1\n";
  EXPECT_EQ(error_of([&] { read_returns_csv(d / "r.csv"); }),
            (d / "r.csv").string() + ":3: column 'range_m': '4o0' is not a number");
  std::ofstream(d / "f.csv") << "time_s,range_m,scan_azimuth_deg,flags\n1,400,0,-1\n";
  EXPECT_NE(error_of([&] { read_returns_csv(d / "f.csv"); }).find(":2: column 'flags'"), std::string::npos);
  std::ofstream(d / "m.csv") << "time_s,range_m,flags\n1,2,3\n";
  EXPECT_NE(error_of([&] { read_returns_csv(d / "m.csv"); }).find("Missing column \"scan_azimuth_deg\""),
            std::string::npos);
  std::ofstream(d / "i.csv") << "time_s,latitude_deg,longitude_deg,height_m,roll_deg,pitch_deg,heading_deg\n"
                                "1.0,95,20,30,1,2,3\n";
  EXPECT_NE(error_of([&] { read_ins_csv(d / "i.csv", {}); }).find(":2: column 'latitude_deg'"), std::string::npos);
  // A file that cannot be opened is named, with the reason.
  EXPECT_EQ(error_of([&] { read_returns_csv(d / "absent.csv"); }),
            (d / "absent.csv").string() + ": Can not open file \"" + (d / "absent.csv").string() +
                "\" because \"No such file or directory\".");
  EXPECT_NE(error_of([&] { InsCsvStream s(d / "absent.csv", {}); }).find("Can not open file"), std::string::npos);
  std::ofstream(d / "t.sbet", std::ios::binary) << std::string(200, '\0');
  EXPECT_NE(error_of([&] { read_sbet(d / "t.sbet", 0, {}); }).find("200 bytes is not a whole number of 136-byte SBET records"),
            std::string::npos);
  fs::remove_all(d);
}

// The audit's D12 and D13: a time beyond int64 nanoseconds wrapped silently; impossible INS
// values (a height or roll of 1e300, an SBET latitude of 100 rad) were accepted; binary junk was
// reported at "line -1".
TEST(Replay, ImpossibleValuesAndJunkAreRefusedClearly) {
  EXPECT_FALSE(parse_time_ns("14000000038"));   // 1.4e10 s: would wrap int64 nanoseconds
  EXPECT_FALSE(parse_time_ns("-99999999999.5"));
  EXPECT_TRUE(parse_time_ns("8999999999.999999999"));
  const fs::path d = temp_dir();
  const std::string head = "time_s,latitude_deg,longitude_deg,height_m,roll_deg,pitch_deg,heading_deg\n";
  std::ofstream(d / "h.csv") << head << "1.0,10,20,30,1,2,3\n2.0,10,20,1e300,1,2,3\n";
  EXPECT_EQ(error_of([&] { read_ins_csv(d / "h.csv", {}); }),
            (d / "h.csv").string() + ":3: column 'height_m': 1e+300 outside [-10000, 100000]");
  std::ofstream(d / "r.csv") << head << "1.0,10,20,30,1e300,2,3\n";
  EXPECT_NE(error_of([&] { read_ins_csv(d / "r.csv", {}); }).find(":2: column 'roll_deg'"), std::string::npos);
  std::ofstream(d / "t.csv") << head << "14000000038,10,20,30,1,2,3\n";
  EXPECT_NE(error_of([&] { read_ins_csv(d / "t.csv", {}); }).find(":2: column 'time_s'"), std::string::npos);
  {
    std::array<double, 17> rec{};
    rec[0] = 1000.0;
    rec[1] = 100.0;  // latitude in radians: impossible
    std::ofstream(d / "l.sbet", std::ios::binary).write(reinterpret_cast<const char*>(rec.data()), sizeof rec);
  }
  EXPECT_NE(error_of([&] { read_sbet(d / "l.sbet", 0, {}); }).find("record 1 (byte 0): latitude beyond"), std::string::npos);
  // What the daemon refuses in a sample is refused in the file, with the line and column (the
  // fuzzer found a scan angle of -944 degrees read without a word).
  const std::string rhead = "time_s,range_m,scan_azimuth_deg,flags\n";
  std::ofstream(d / "a.csv") << rhead << "1.0,500,10,1\n1.1,500,-943.999846,1\n";
  EXPECT_EQ(error_of([&] { read_returns_csv(d / "a.csv"); }),
            (d / "a.csv").string() + ":3: column 'scan_azimuth_deg': expected an angle within +-720 degrees");
  std::ofstream(d / "z.csv") << rhead << "1.0,0,10,1\n";
  EXPECT_NE(error_of([&] { read_returns_csv(d / "z.csv"); }).find(":2: column 'range_m': expected a range in (0, 1e9] m"),
            std::string::npos);
  // A time the parser can hold but no sample may carry (beyond +-4e9 s) is refused here with the
  // line, not later by the daemon's sample check (the fuzzer found a return at 6.4e9 s).
  std::ofstream(d / "f.csv") << rhead << "1.0,500,10,1\n6400000000.1,500,10,1\n";
  EXPECT_EQ(error_of([&] { read_returns_csv(d / "f.csv"); }),
            (d / "f.csv").string() + ":3: column 'time_s': '6400000000.1' is beyond +-4e9 s (126 years from the GPS epoch)");
  std::ofstream(d / "g.csv") << head << "-6400000000.1,10,20,30,1,2,3\n";
  EXPECT_NE(error_of([&] { read_ins_csv(d / "g.csv", {}); }).find(":2: column 'time_s': '-6400000000.1' is beyond"),
            std::string::npos);
  std::ofstream(d / "p.csv") << "time_s,ping,beam_angle_deg,range_m,flags\n1.0,0,1000,50,1\n";
  EXPECT_NE(error_of([&] { read_pings_csv(d / "p.csv"); }).find(":2: column 'beam_angle_deg'"), std::string::npos);
  std::string junk(3000, '\0');
  for (std::size_t i = 0; i < junk.size(); ++i) junk[i] = static_cast<char>((i * 2654435761u) >> 13);
  std::ofstream(d / "j.csv", std::ios::binary) << junk;
  const std::string e = error_of([&] { read_returns_csv(d / "j.csv"); });
  EXPECT_NE(e, "");
  EXPECT_EQ(e.find("line -1"), std::string::npos) << e;
  fs::remove_all(d);
}

// pings.csv (CONVENTIONS.md): one row per beam, beams of a ping at its time; written and read
// back exactly to the file's precision (0.1 mm, 1e-6 degree); columns by name; a beam at another
// time than its ping, a negative ping and a twtt_s-only file are refused naming file, line and
// column.
TEST(Replay, PingsRoundTripAndTheirErrors) {
  const fs::path d = temp_dir();
  std::vector<ReturnSample> beams;
  for (int ping = 0; ping < 3; ++ping) {
    for (int b = 0; b < 5; ++b) {
      ReturnSample r;
      r.time_ns = 1'400'000'000'000'000'000 + ping * 200'000'000LL;
      r.scan_angle_rad = (-60.0 + 30.0 * b) * std::numbers::pi / 180.0;
      r.range_m = 50.0 + 7.25 * b + ping;
      r.flags = b == 2 ? 0u : 1u;
      beams.push_back(r);
    }
  }
  write_pings_csv(d / "pings.csv", beams);
  const std::vector<ReturnSample> back = read_pings_csv(d / "pings.csv").beams;
  ASSERT_EQ(back.size(), beams.size());
  for (std::size_t i = 0; i < beams.size(); ++i) {
    EXPECT_EQ(back[i].time_ns, beams[i].time_ns);
    EXPECT_NEAR(back[i].range_m, beams[i].range_m, 5e-5);
    EXPECT_NEAR(back[i].scan_angle_rad, beams[i].scan_angle_rad, 1e-8);
    EXPECT_EQ(back[i].flags, beams[i].flags);
  }
  std::ifstream in(d / "pings.csv");
  std::string header, first;
  std::getline(in, header);
  std::getline(in, first);
  EXPECT_EQ(header, "time_s,ping,beam_angle_deg,range_m,flags");
  EXPECT_EQ(first.substr(0, 23), "1400000000.000000000,0,");

  std::ofstream(d / "o.csv") << "flags,range_m,beam_angle_deg,ping,time_s,extra\n1,50,0,0,1,x\n1,51,1,0,1,y\n";
  EXPECT_EQ(read_pings_csv(d / "o.csv").beams.size(), 2u);
  std::ofstream(d / "t.csv") << "time_s,ping,beam_angle_deg,range_m,flags\n1,0,0,50,1\n1.5,0,1,50,1\n";
  EXPECT_NE(error_of([&] { read_pings_csv(d / "t.csv"); }).find(":3: column 'time_s': a beam of ping 0 at another time"),
            std::string::npos);
  std::ofstream(d / "n.csv") << "time_s,ping,beam_angle_deg,range_m,flags\n1,-2,0,50,1\n";
  EXPECT_NE(error_of([&] { read_pings_csv(d / "n.csv"); }).find(":2: column 'ping'"), std::string::npos);
  // Two-way travel times instead of ranges: read as times, written back the same.
  std::vector<double> twtt(beams.size());
  for (std::size_t i = 0; i < twtt.size(); ++i) twtt[i] = 0.06 + 1e-4 * static_cast<double>(i);
  write_pings_csv(d / "tw.csv", beams, twtt);
  const PingsFile tw = read_pings_csv(d / "tw.csv");
  ASSERT_EQ(tw.twtt_s.size(), twtt.size());
  for (std::size_t i = 0; i < twtt.size(); ++i) EXPECT_NEAR(tw.twtt_s[i], twtt[i], 1e-9);
  std::ofstream(d / "w.csv") << "time_s,ping,beam_angle_deg,twtt_s,flags\n1,0,0,-0.07,1\n";
  EXPECT_NE(error_of([&] { read_pings_csv(d / "w.csv"); }).find(":2: column 'twtt_s'"), std::string::npos);
  std::ofstream(d / "x.csv") << "time_s,ping,beam_angle_deg,flags\n1,0,0,1\n";
  EXPECT_NE(error_of([&] { read_pings_csv(d / "x.csv"); }).find(":1: column 'range_m'"), std::string::npos);
  // svp.csv: round trip, and depths that do not increase named by line.
  write_svp_csv(d / "svp.csv", SoundSpeedProfile({{0.0, 1520.0}, {10.0, 1500.5}, {60.0, 1487.25}}));
  const SoundSpeedProfile svp = read_svp_csv(d / "svp.csv");
  ASSERT_EQ(svp.samples().size(), 3u);
  EXPECT_DOUBLE_EQ(svp.samples()[2].speed_mps, 1487.25);
  std::ofstream(d / "s.csv") << "depth_m,sound_speed_mps\n0,1500\n10,1490\n5,1480\n";
  EXPECT_NE(error_of([&] { read_svp_csv(d / "s.csv"); }).find(":4: column 'depth_m'"), std::string::npos);
  fs::remove_all(d);
}

// --- Real files from other tools (tests/data/real/README.md) -----------------------------------

const fs::path kRealData = CALMON_REAL_DATA_DIR;

// pdal-2-points.expected.csv: the two records as decoded with numpy, 17 fields, 17 significant
// digits (which give back every double exactly).
std::vector<std::array<double, 17>> expected_sbet_records() {
  std::ifstream in(kRealData / "pdal-2-points.expected.csv");
  std::string line;
  std::getline(in, line);  // header
  std::vector<std::array<double, 17>> out;
  while (std::getline(in, line)) {
    std::array<double, 17> r{};
    const char* p = line.c_str();
    for (double& v : r) {
      char* end = nullptr;
      v = std::strtod(p, &end);
      p = *end == ',' ? end + 1 : end;
    }
    out.push_back(r);
  }
  return out;
}

// Every field calmon takes from a real Applanix SBET is the independently decoded value, to the
// bit: time, position, roll, pitch, and the true heading, which is the platform heading minus
// the wander angle.
TEST(RealSbet, EveryFieldCalmonReadsIsTheDecodedValue) {
  const auto want = expected_sbet_records();
  ASSERT_EQ(want.size(), 2u);
  const InsDefaults defaults{{1e-4, 2e-4, 3e-4}, {0.1, 0.2, 0.3}};
  for (const int week : {0, 2345}) {
    const std::int64_t offset = sbet_offset_ns(0.0, week);
    const auto ins = read_sbet(kRealData / "pdal-2-points.sbet", offset, defaults);
    ASSERT_EQ(ins.size(), 2u);
    for (std::size_t i = 0; i < 2; ++i) {
      const auto& w = want[i];
      const InsSample& s = ins[i];
      EXPECT_EQ(s.time_ns, std::llround(w[0] * 1e9) + offset);
      EXPECT_EQ(s.position.latitude_rad, w[1]);
      EXPECT_EQ(s.position.longitude_rad, w[2]);
      EXPECT_EQ(s.position.height_m, w[3]);
      EXPECT_EQ(s.roll_rad, w[7]);
      EXPECT_EQ(s.pitch_rad, w[8]);
      EXPECT_EQ(s.heading_rad, w[9] - w[10]);
      // The file's README: a true heading near 175.83 degrees, the platform heading 174.57. The
      // tolerance, 0.05 degree, holds both records (175.827 and 175.847: the vehicle turns at
      // 4 degrees a second); the wander angle taken the wrong way or not at all is 1.26 degrees
      // off.
      EXPECT_NEAR(s.heading_rad * 180.0 / std::numbers::pi, 175.83, 0.05);
      EXPECT_EQ(s.sigma_attitude_rad, defaults.sigma_attitude_rad);
      EXPECT_EQ(s.sigma_position_m, defaults.sigma_position_m);
    }
  }
  // The stream that the replay and the streamed batch use, one record at a time: the same.
  SbetStream stream(kRealData / "pdal-2-points.sbet", 0, defaults);
  std::array<InsSample, 1> one;
  std::vector<InsSample> got;
  while (stream.read(one) == 1) got.push_back(one[0]);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[1].time_ns, std::llround(want[1][0] * 1e9));
  EXPECT_EQ(got[1].heading_rad, want[1][9] - want[1][10]);
}

// PDAL's badfile.sbet: one whole record and 135 bytes. Refused, with the file, its size and what
// is wrong, before the record that is whole is used (a replay publishes as it reads).
TEST(RealSbet, ABadFileIsRefusedBeforeAnyRecordIsUsed) {
  const fs::path bad = kRealData / "pdal-badfile.sbet";
  const std::string why = bad.string() + ": 271 bytes is not a whole number of 136-byte SBET records (1 and 135 bytes over)";
  EXPECT_NE(error_of([&] { read_sbet(bad, 0, {}); }).find(why), std::string::npos) << error_of([&] { read_sbet(bad, 0, {}); });
  EXPECT_NE(error_of([&] { SbetStream s(bad, 0, {}); }).find(why), std::string::npos);
}

// R_n_b = Rz(heading) Ry(pitch) Rx(roll), against a real INS: the body rates that calmon's
// trajectory derives from the two recorded attitudes (so3_log of R_a^T R_b over the 5 ms between
// them) are the angular rates the INS itself recorded in the later record (x forward, y
// starboard, z down, as calmon's b), which integrate the interval before it. They agree to 1.2e-6,
// 4e-6 and 6.2e-5 rad/s; the tolerance, 1e-4 rad/s, is above that and far below what a wrong
// convention gives: Rx Ry Rz instead moves a component by roll or pitch times the heading rate
// (above 1.5e-3 rad/s here; checked below), and a sign taken the wrong way moves it by twice its
// value (1.7e-3 rad/s at the least).
TEST(RealSbet, TheTrajectorysBodyRatesAreTheOnesTheInsRecorded) {
  const auto want = expected_sbet_records();
  ASSERT_EQ(want.size(), 2u);
  auto ins = read_sbet(kRealData / "pdal-2-points.sbet", 0, {});
  const std::int64_t t0 = ins[0].time_ns, t1 = ins[1].time_ns;
  const Trajectory traj(ins, 1'000'000'000);
  InterpolatedPose mid;
  ASSERT_EQ(traj.pose_at(t0 + (t1 - t0) / 2, mid, true), PoseStatus::ok);
  const Eigen::Vector3d recorded(want[1][14], want[1][15], want[1][16]);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(mid.omega_b_radps[k], recorded[k], 1e-4) << "axis " << k;

  // The other rotation order on the same angles, to show the tolerance tells the two apart.
  auto rx_ry_rz = [](double r, double p, double h) { return Eigen::Matrix3d(rot_x(r) * rot_y(p) * rot_z(h)); };
  const Eigen::Matrix3d Ra = rx_ry_rz(ins[0].roll_rad, ins[0].pitch_rad, ins[0].heading_rad);
  const Eigen::Matrix3d Rb = rx_ry_rz(ins[1].roll_rad, ins[1].pitch_rad, ins[1].heading_rad);
  const Eigen::Vector3d wrong = so3_log(Ra.transpose() * Rb) / (static_cast<double>(t1 - t0) * 1e-9);
  EXPECT_GT((wrong - recorded).cwiseAbs().maxCoeff(), 1.5e-3);

  // At either record the interpolated attitude gives back its angles (1e-12 rad: the round
  // trip through the rotation matrix).
  for (std::size_t i = 0; i < 2; ++i) {
    InterpolatedPose at;
    ASSERT_EQ(traj.pose_at(ins[i].time_ns, at, true), PoseStatus::ok);
    EXPECT_NEAR(at.roll_rad, want[i][7], 1e-12);
    EXPECT_NEAR(at.pitch_rad, want[i][8], 1e-12);
    EXPECT_NEAR(at.heading_rad, want[i][9] - want[i][10], 1e-12);
  }
}

// A real cast in CARIS SVP format (CIDCO's SVP-0.svp): read as its 96 depth/speed pairs, by
// read_svp's detection too; the same bytes with CRLF line ends read the same.
TEST(RealSvp, ACarisCastIsReadAsItsSamples) {
  const fs::path file = kRealData / "cidco-SVP-0.svp";
  // The pairs as the file's text gives them (this test's own reading: lines 4 on, two numbers).
  std::vector<std::pair<double, double>> want;
  {
    std::ifstream in(file);
    std::string line;
    for (int n = 1; std::getline(in, line); ++n) {
      if (n <= 3) continue;
      std::istringstream f(line);
      double d = 0, c = 0;
      ASSERT_TRUE(f >> d >> c) << n;
      want.emplace_back(d, c);
    }
  }
  ASSERT_EQ(want.size(), 96u);
  for (const SoundSpeedProfile& svp : {read_caris_svp(file), read_svp(file)}) {
    ASSERT_EQ(svp.samples().size(), want.size());
    for (std::size_t i = 0; i < want.size(); ++i) {
      EXPECT_EQ(svp.samples()[i].depth_m, want[i].first) << i;
      EXPECT_EQ(svp.samples()[i].speed_mps, want[i].second) << i;
    }
  }
  const fs::path d = temp_dir();
  {
    std::ifstream in(file);
    std::ofstream out(d / "crlf.svp", std::ios::binary);
    for (std::string line; std::getline(in, line);) out << line << "\r\n";
  }
  const SoundSpeedProfile crlf = read_svp(d / "crlf.svp");
  ASSERT_EQ(crlf.samples().size(), want.size());
  EXPECT_EQ(crlf.samples().back().speed_mps, want.back().second);
  fs::remove_all(d);
}

// A CARIS Section line's time is UTC ("YYYY-DDD HH:MM:SS"); held here against libc's timegm of
// the calendar date (2018-298 is 25 October), and turned into GPS time with tzdata's leap seconds:
// GPS ran 18 s ahead of UTC from 2017 on, 13 s in 1999-2005, 0 at its epoch (1980-01-06).
TEST(Replay, CarisSectionTimesAreUtcTurnedIntoGpsTime) {
  auto utc = [](int y, int mon, int d, int h, int m, int sec) {
    std::tm t{};
    t.tm_year = y - 1900;
    t.tm_mon = mon - 1;
    t.tm_mday = d;
    t.tm_hour = h;
    t.tm_min = m;
    t.tm_sec = sec;
    return static_cast<std::int64_t>(timegm(&t));
  };
  EXPECT_EQ(caris_section_utc_s("Section 2018-298 15:12:46 0:0:0 0:0:0"), utc(2018, 10, 25, 15, 12, 46));
  EXPECT_EQ(caris_section_utc_s("Section 2024-060 08:00 45:00:00 -64:00:00"), utc(2024, 2, 29, 8, 0, 0));  // leap year, no seconds
  EXPECT_EQ(caris_section_utc_s("Section 2023-365 23:59:59"), utc(2023, 12, 31, 23, 59, 59));
  for (const char* bad : {"Section 2023-366 00:00:00", "Section 2018-298", "Section 2018-298 24:00:00", "Section 18-298 10:00:00",
                          "Section 2018-298T15:12:46", "Section 2018/298 15:12:46", "Section 2018-298 15:61:00", "Cast 2018-298 15:12:46"}) {
    EXPECT_FALSE(caris_section_utc_s(bad)) << bad;
  }
  const std::int64_t gps_epoch = utc(1980, 1, 6, 0, 0, 0);
  EXPECT_EQ(gps_ns_from_utc(gps_epoch), 0);
  EXPECT_EQ(gps_ns_from_utc(utc(2018, 10, 25, 15, 12, 46)), (utc(2018, 10, 25, 15, 12, 46) - gps_epoch + 18) * 1'000'000'000);
  EXPECT_EQ(gps_ns_from_utc(utc(2000, 6, 1, 0, 0, 0)), (utc(2000, 6, 1, 0, 0, 0) - gps_epoch + 13) * 1'000'000'000);
  EXPECT_EQ(gps_ns_from_utc(utc(2016, 12, 31, 23, 59, 59)), (utc(2016, 12, 31, 23, 59, 59) - gps_epoch + 17) * 1'000'000'000);
  EXPECT_EQ(gps_ns_from_utc(utc(2017, 1, 1, 0, 0, 0)), (utc(2017, 1, 1, 0, 0, 0) - gps_epoch + 18) * 1'000'000'000);
  EXPECT_NE(error_of([&] { gps_ns_from_utc(gps_epoch - 1); }).find("before the GPS epoch"), std::string::npos);
  EXPECT_NE(error_of([&] { gps_ns_from_utc(gps_epoch, "/nonexistent/leap-seconds.list"); })
                .find("cannot read the leap seconds (/nonexistent/leap-seconds.list, Debian's tzdata)"),
            std::string::npos);
}

// A file of several casts, each ping to take its own by time: every cast read, at its Section
// line's GPS time, labelled with it; one cast or svp.csv is one profile for every ping. A Section
// time that cannot be read, or two casts at one time, are refused with the line.
TEST(Replay, ASvpFileOfSeveralCastsIsReadWithTheCastsTimes) {
  const fs::path d = temp_dir();
  auto write = [&](const char* name, const std::string& text) {
    std::ofstream(d / name, std::ios::binary) << text;
    return d / name;
  };
  const auto two = write("two.svp", "[SVP_VERSION_2]\ntwo.svp\nSection 2018-298 18:40:02 0:0:0 0:0:0\n0.5 1451\n12 1456\n"
                                    "Section 2018-298 15:12:46 0:0:0 0:0:0\n0.5 1450\n10 1455\n");
  const SoundSpeedCasts c = read_svp_casts(two, CastSelection::nearest_in_time);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.selection(), CastSelection::nearest_in_time);
  // In time order (the file's second cast first), at their GPS times.
  EXPECT_EQ(c.casts()[0].time_ns, gps_ns_from_utc(*caris_section_utc_s("Section 2018-298 15:12:46")));
  EXPECT_EQ(c.casts()[1].time_ns - c.casts()[0].time_ns, (3 * 3600 + 27 * 60 + 16) * 1'000'000'000LL);
  EXPECT_EQ(c.casts()[0].label, "cast 2 (Section 2018-298 15:12:46 0:0:0 0:0:0)");
  EXPECT_EQ(c.casts()[0].profile.samples()[1].depth_m, 10.0);
  EXPECT_EQ(c.casts()[1].profile.samples()[1].depth_m, 12.0);
  // One cast, or svp.csv: one profile, whatever its Section says.
  EXPECT_EQ(read_svp_casts(write("one.svp", "[SVP_VERSION_2]\none.svp\nSection when?\n0.5 1450\n10 1455\n"),
                           CastSelection::previous_in_time)
                .size(),
            1u);
  EXPECT_EQ(read_svp_casts(write("p.csv", "depth_m,sound_speed_mps\n0,1500\n20,1490\n"), CastSelection::previous_in_time).size(), 1u);
  const auto undated = write("undated.svp", "[SVP_VERSION_2]\nu.svp\nSection 2018-298 15:12:46\n0.5 1450\nSection morning\n0.5 1451\n");
  EXPECT_NE(error_of([&] { read_svp_casts(undated, CastSelection::previous_in_time); })
                .find("undated.svp:5: 'Section morning': expected 'Section YYYY-DDD HH:MM:SS' (UTC)"),
            std::string::npos);
  const auto same = write("same.svp", "[SVP_VERSION_2]\ns.svp\nSection 2018-298 15:12:46\n0.5 1450\nSection 2018-298 15:12:46\n0.5 1451\n");
  EXPECT_NE(error_of([&] { read_svp_casts(same, CastSelection::previous_in_time); })
                .find("same.svp:5: cast 2 has the time of cast 1"),
            std::string::npos);
  const auto empty = write("empty.svp", "[SVP_VERSION_2]\ne.svp\nSection 2018-298 15:12:46\n0.5 1450\nSection 2018-298 16:00:00\n");
  EXPECT_NE(error_of([&] { read_svp_casts(empty, CastSelection::previous_in_time); }).find("empty.svp:5: cast 2 has no sound-speed samples"),
            std::string::npos);
  fs::remove_all(d);
}

// A CARIS SVP file that calmon cannot use is refused with the file, the line and what is wrong;
// one of several casts is not chosen silently, and each can be chosen.
TEST(Replay, CarisSvpErrorsNameTheLineAndSeveralCastsAreRefused) {
  const fs::path d = temp_dir();
  auto write = [&](const char* name, const std::string& text) {
    std::ofstream(d / name, std::ios::binary) << text;
    return d / name;
  };
  const std::string head = "[SVP_VERSION_2]\ncast.svp\nSection 2018-298 15:12:46 0:0:0 0:0:0\n";
  const auto two = write("two.svp", head + "0.5 1450\n10 1455\nSection 2018-298 18:40:02 0:0:0 0:0:0\n0.5 1451\n12 1456\n");
  const std::string e2 = error_of([&] { read_svp(two); });
  EXPECT_NE(e2.find("two.svp: 2 casts; one profile was asked for: choose the cast (--svp-cast K), or let each ping take its "
                    "cast by time (without --svp-cast; --svp-select)"),
            std::string::npos)
      << e2;
  EXPECT_NE(e2.find("cast 1, line 3: Section 2018-298 15:12:46"), std::string::npos) << e2;
  EXPECT_NE(e2.find("cast 2, line 6: Section 2018-298 18:40:02"), std::string::npos) << e2;
  // Chosen, each cast is read as its own samples; one beyond the file's is refused, listed.
  const SoundSpeedProfile first = read_svp(two, 1), second = read_svp(two, 2);
  ASSERT_EQ(first.samples().size(), 2u);
  ASSERT_EQ(second.samples().size(), 2u);
  EXPECT_EQ(first.samples()[1].depth_m, 10.0);
  EXPECT_EQ(second.samples()[0].speed_mps, 1451.0);
  EXPECT_EQ(second.samples()[1].depth_m, 12.0);
  EXPECT_NE(error_of([&] { read_svp(two, 3); }).find("two.svp: 2 casts; no cast 3\n  cast 1, line 3"), std::string::npos);
  const auto up = write("up.svp", head + "0.5 1450\n10 1455\n9.5 1455.1\n");
  EXPECT_NE(error_of([&] { read_svp(up); }).find("up.svp:6: depth: depths must increase (an upcast: keep the downcast)"), std::string::npos);
  const auto nan = write("nan.svp", head + "0.5 x1450\n");
  EXPECT_NE(error_of([&] { read_svp(nan); }).find("nan.svp:4: sound speed 'x1450' is not a number"), std::string::npos);
  const auto slow = write("slow.svp", head + "0.5 340\n");
  EXPECT_NE(error_of([&] { read_svp(slow); }).find("slow.svp:4: sound speed: expected 1000 to 2000 m/s"), std::string::npos);
  const auto one = write("one.svp", head + "0.5\n");
  EXPECT_NE(error_of([&] { read_svp(one); }).find("one.svp:4: expected a depth and a sound speed"), std::string::npos);
  const auto early = write("early.svp", "[SVP_VERSION_2]\ncast.svp\n0.5 1450\n");
  EXPECT_NE(error_of([&] { read_svp(early); }).find("early.svp:3: samples before the first Section line"), std::string::npos);
  const auto none = write("none.svp", head);
  EXPECT_NE(error_of([&] { read_svp(none); }).find("none.svp:3: cast 1 has no sound-speed samples"), std::string::npos);
  EXPECT_NE(error_of([&] { read_caris_svp(write("csv.svp", "depth_m,sound_speed_mps\n0,1500\n")); })
                .find("csv.svp:1: expected [SVP_VERSION_1] or [SVP_VERSION_2]"),
            std::string::npos);
  // Without the CARIS header read_svp reads svp.csv.
  const SoundSpeedProfile csv = read_svp(write("p.csv", "depth_m,sound_speed_mps\n0,1500\n20,1490\n"));
  ASSERT_EQ(csv.samples().size(), 2u);
  EXPECT_EQ(csv.samples()[1].speed_mps, 1490.0);
  EXPECT_NE(error_of([&] { read_svp(d / "p.csv", 2); }).find("p.csv: an svp.csv is one profile; no cast 2"), std::string::npos);
  fs::remove_all(d);
}

}  // namespace
}  // namespace calmon
