// Per-sortie health files: whole lines only, continuation after a restart, atomic summary.
#include "calmon/sortie_log.hpp"

#include <gtest/gtest.h>

#include <sys/resource.h>
#include <unistd.h>

#include <csignal>

#include <filesystem>
#include <fstream>

namespace calmon {
namespace {

namespace fs = std::filesystem;

struct TempDir {
  fs::path path = fs::temp_directory_path() / ("calmon_test_sortie_" + std::to_string(::getpid()));
  TempDir() { fs::create_directories(path); }
  ~TempDir() { fs::remove_all(path); }
};

std::vector<std::string> lines(const fs::path& p) {
  std::ifstream in(p);
  std::vector<std::string> out;
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

TEST(SortieLog, RestartContinuesTheSortieAndRepairsACutLine) {
  TempDir t;
  fs::path dir;
  {
    SortieLog log(t.path, "lidar0", "s1", 60.0);
    EXPECT_FALSE(log.continued());
    log.health({{"n", 1}});
    log.health({{"n", 2}});
    log.alert({{"a", 1}});
    dir = log.dir();
  }
  // A crash in the middle of a write leaves a cut line.
  std::ofstream(dir / "health.jsonl", std::ios::app) << "{\"n\": 3, \"trunc";
  {
    SortieLog log(t.path, "lidar0", "s1", 60.0);
    EXPECT_TRUE(log.continued());
    log.health({{"n", 4}});
  }
  const auto h = lines(dir / "health.jsonl");
  ASSERT_EQ(h.size(), 3u);
  EXPECT_EQ(nlohmann::json::parse(h[0])["n"], 1);
  EXPECT_EQ(nlohmann::json::parse(h[2])["n"], 4);
  for (const auto& l : h) EXPECT_TRUE(nlohmann::json::accept(l)) << l;
  EXPECT_EQ(lines(dir / "alerts.jsonl").size(), 1u);
}

TEST(SortieLog, WithoutAnIdTheNewestUnfinishedSortieIsContinued) {
  TempDir t;
  std::string first;
  {
    SortieLog log(t.path, "lidar0", "", 60.0);
    first = log.id();
    log.health({{"n", 1}});
  }
  {
    SortieLog again(t.path, "lidar0", "", 60.0);
    EXPECT_EQ(again.id(), first);
    EXPECT_TRUE(again.continued());
    again.close({{"done", true}});
  }
  // A closed sortie is not continued: a new one starts (named by the time, so wait a second).
  ::sleep(1);
  SortieLog next(t.path, "lidar0", "", 60.0);
  EXPECT_NE(next.id(), first);
  EXPECT_FALSE(next.continued());
}

TEST(SortieLog, SummaryIsWrittenAtomically) {
  TempDir t;
  SortieLog log(t.path, "lidar0", "s2", 60.0);
  log.close({{"duration_s", 12.5}});
  EXPECT_TRUE(fs::exists(log.dir() / "summary.json"));
  EXPECT_FALSE(fs::exists(log.dir() / "summary.json.tmp"));
  std::ifstream in(log.dir() / "summary.json");
  EXPECT_EQ(nlohmann::json::parse(in)["duration_s"], 12.5);
}

// A full disk, made here with a file-size limit (EFBIG, the same path in the log as ENOSPC): the
// log never throws, counts each line it could not write, leaves whole lines only (a line cut
// short by the limit is removed again), and writes again as soon as it can.
TEST(SortieLog, AFullDiskLosesLinesCountedNeverHalfWritten) {
  TempDir t;
  std::signal(SIGXFSZ, SIG_IGN);  // as calmond does: the write fails instead of killing us
  rlimit old{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &old), 0);
  SortieLog log(t.path, "lidar0", "full", 60.0);
  const nlohmann::json line = {{"time_s", 1.0}, {"padding", std::string(100, 'x')}};  // 130 bytes a line
  rlimit lim = old;
  lim.rlim_cur = 1000;  // room for 7 whole lines and a part of the 8th
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &lim), 0);
  int written = 0, lost = 0;
  for (int k = 0; k < 20; ++k) (log.health(line) ? written : lost)++;
  EXPECT_NO_THROW((void)log.close({{"ok", true}}));
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &old), 0);     // space returns
  EXPECT_EQ(written, 7);
  EXPECT_EQ(lost, 13);
  EXPECT_EQ(log.lines_lost(), 13u);
  EXPECT_FALSE(log.last_error().empty());
  const auto before = lines(log.dir() / "health.jsonl");
  EXPECT_EQ(before.size(), 7u);
  for (const auto& l : before) EXPECT_TRUE(nlohmann::json::accept(l)) << l;
}

TEST(SortieLog, WritingResumesWhenSpaceReturns) {
  TempDir t;
  std::signal(SIGXFSZ, SIG_IGN);
  rlimit old{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &old), 0);
  SortieLog log(t.path, "lidar0", "full", 60.0);
  const nlohmann::json line = {{"time_s", 1.0}, {"padding", std::string(100, 'x')}};
  rlimit lim = old;
  lim.rlim_cur = 1000;
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &lim), 0);
  for (int k = 0; k < 10; ++k) log.health(line);
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &old), 0);
  EXPECT_TRUE(log.health({{"time_s", 2.0}}));
  EXPECT_TRUE(log.last_error().empty());
  EXPECT_TRUE(log.close({{"ok", true}}));
  const auto all = lines(log.dir() / "health.jsonl");
  ASSERT_EQ(all.size(), 8u);  // 7 before the limit, the one after; the cut 8th removed
  for (const auto& l : all) EXPECT_TRUE(nlohmann::json::accept(l)) << l;
  EXPECT_EQ(nlohmann::json::parse(all.back())["time_s"], 2.0);
  EXPECT_EQ(log.lines_lost(), 3u);
  EXPECT_TRUE(fs::exists(log.dir() / "summary.json"));
}

}  // namespace
}  // namespace calmon
