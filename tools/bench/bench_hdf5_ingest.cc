// Benchmark of HDF5 ingest (not a test): steps/s and peak RSS of reading a LIBERO-layout HDF5 file
// (written by the tests' h5test::WriteLiberoFile, synthetic values) two ways:
//
//   arrays    per demo, the datasets tools/bench/bench_hdf5_ingest.py reads with h5py (actions,
//             obs/{ee_pos, ee_ori, gripper_states, joint_states, agentview_rgb, eye_in_hand_rgb})
//             into memory with formats/hdf5/hdf5_access.h (ReadNumeric as doubles, ReadImages as
//             uint8), then dropped; one thread (the HDF5 lock serialises reads anyway).
//   episodes  the "robomimic" reader as ingest runs it: Open, then Decode of every demo on N
//             threads (std::thread over the items); Decode reads under the HDF5 lock, then rotates
//             each frame by 180 degrees and PNG-encodes it (cv::imencode) outside the lock.
//
// Each measurement reads the file once first (warm page cache), repeats --repeats times and
// reports the best and the median; prints one JSON line: mode, threads, demos, steps, seconds
// (best), steps_per_s (best), median_steps_per_s, all_seconds, minor_faults (getrusage ru_minflt
// during the best repeat), all_minor_faults, all_cpu_seconds (user + system), peak_rss_mib (getrusage RUSAGE_SELF ru_maxrss),
// vm_hwm_mib (/proc/self/status VmHWM, this process image only), file_bytes.
//
//   build/tools/bench_hdf5_ingest --write /tmp/libero.hdf5 [--demos 50 --steps 300 --size 128]
//   build/tools/bench_hdf5_ingest --mode arrays /tmp/libero.hdf5 [--repeats 3]
//   build/tools/bench_hdf5_ingest --mode episodes /tmp/libero.hdf5 --threads 2 [--repeats 3]
// tools/bench/bench_hdf5_ingest.py runs these next to h5py + NumPy reading the same datasets.
#include <sys/resource.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "formats/hdf5/hdf5_access.h"
#include "formats/hdf5/hdf5_test_writer.h"
#include "formats/hdf5/robomimic_reader.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot {
namespace {

namespace h5 = lastcot::hdf5;

// The per-demo datasets both sides read in "arrays" mode.
const char* const kNumericKeys[] = {"actions", "obs/ee_pos", "obs/ee_ori", "obs/gripper_states",
                                    "obs/joint_states"};
const char* const kImageKeys[] = {"obs/agentview_rgb", "obs/eye_in_hand_rgb"};

struct Flags {
  std::string write_path;  // --write FILE
  std::string mode;        // --mode arrays|episodes
  std::string file;        // the positional FILE of --mode
  int demos = 50, steps = 300, size = 128, threads = 1, repeats = 3;
};

struct Measurement {
  int64_t demos = 0, steps = 0;
  int64_t png_bytes = 0;  // episodes: total size of the encoded frames (a sanity check)
};

double RuMaxRssMiB() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_maxrss / 1024.0;  // kB on Linux
}

// Minor page faults of this process so far: fresh buffer pages are faulted in (and zeroed) on
// first touch, which on a VM costs about as much as copying them.
int64_t MinorFaults() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_minflt;
}

// User + system CPU seconds of this process so far (all threads): on a shared machine the wall
// time includes waiting for a core, the CPU time does not.
double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_stime.tv_sec + (u.ru_utime.tv_usec + u.ru_stime.tv_usec) * 1e-6;
}

// VmHWM: this process image's peak RSS (ru_maxrss also counts the parent's RSS before exec).
double VmHwmMiB() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;  // kB
  }
  return 0.0;
}

// Reads the whole file once so that the measurements find it in the page cache.
Status WarmPageCache(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return IoError(path + ": cannot open");
  std::vector<char> buf(1 << 20);
  while (in.read(buf.data(), static_cast<std::streamsize>(buf.size())) || in.gcount() > 0) {
  }
  return Status::Ok();
}

// The LIBERO-layout file: the test writer's synthetic demos with images of size x size (the
// writer's generator makes 32x32 images; they are regenerated here with its pixel formula).
Status WriteFile(const Flags& flags) {
  h5test::LiberoFile f = h5test::MakeSyntheticLibero(flags.demos, flags.steps);
  f.width = f.height = flags.size;
  for (auto& [n, demo] : f.demos) {
    for (int cam = 0; cam < 2; ++cam) {
      std::vector<uint8_t>& img = cam == 0 ? demo.agentview : demo.eye_in_hand;
      img.resize(static_cast<size_t>(demo.steps) * flags.size * flags.size * 3);
      size_t i = 0;
      for (int64_t t = 0; t < demo.steps; ++t)
        for (int y = 0; y < flags.size; ++y)
          for (int x = 0; x < flags.size; ++x)
            for (int c = 0; c < 3; ++c) img[i++] = h5test::SyntheticPixel(n, cam, t, y, x, c);
    }
  }
  return h5test::WriteLiberoFile(flags.write_path, f);
}

// "arrays": every demo's datasets into memory, dropped after each demo.
Result<Measurement> ReadArrays(const std::string& path) {
  std::lock_guard<std::mutex> lock(h5::Hdf5Mutex());
  LASTCOT_ASSIGN_OR_RETURN(H5::H5File file, h5::OpenFile(path));
  Measurement m;
  try {
    H5::Group data = file.openGroup("data");
    const hsize_t n = data.getNumObjs();
    for (hsize_t i = 0; i < n; ++i) {
      H5::Group demo = data.openGroup(data.getObjnameByIdx(i));
      std::vector<h5::Array> arrays;
      std::vector<h5::Images> images;
      for (const char* key : kNumericKeys) {
        LASTCOT_ASSIGN_OR_RETURN(h5::Array a, h5::ReadNumeric(demo, key));
        arrays.push_back(std::move(a));
      }
      for (const char* key : kImageKeys) {
        LASTCOT_ASSIGN_OR_RETURN(h5::Images im, h5::ReadImages(demo, key));
        images.push_back(std::move(im));
      }
      ++m.demos;
      m.steps += static_cast<int64_t>(arrays[0].dims[0]);
    }
  } catch (const H5::Exception& e) {
    return DataLoss(path + ": " + h5::H5Message(e));
  }
  return m;
}

// "episodes": the robomimic reader's Open + Decode of every demo on `threads` threads.
Result<Measurement> ReadEpisodes(const EpisodeReader& reader, const std::string& path,
                                 int threads) {
  LASTCOT_ASSIGN_OR_RETURN(std::unique_ptr<ItemCursor> cursor, reader.Open(path));
  std::vector<RawItem> items;
  while (true) {
    LASTCOT_ASSIGN_OR_RETURN(std::optional<RawItem> item, cursor->Next());
    if (!item) break;
    items.push_back(std::move(*item));
  }
  std::atomic<size_t> next{0};
  std::atomic<int64_t> steps{0}, png_bytes{0};
  std::mutex error_mu;
  Status error = Status::Ok();
  auto work = [&] {
    for (size_t i = next++; i < items.size(); i = next++) {
      Result<Episode> ep = reader.Decode(items[i]);
      if (!ep.ok()) {
        std::lock_guard<std::mutex> lock(error_mu);
        if (error.ok()) error = ep.status();
        continue;
      }
      steps += ep->num_steps();
      int64_t bytes = 0;
      for (const CameraStream& cam : ep->cameras) {
        for (const std::string& png : cam.rgb) bytes += static_cast<int64_t>(png.size());
      }
      png_bytes += bytes;
    }  // the episode is dropped here
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (std::thread& t : pool) t.join();
  LASTCOT_RETURN_IF_ERROR(error);
  Measurement m;
  m.demos = static_cast<int64_t>(items.size());
  m.steps = steps;
  m.png_bytes = png_bytes;
  return m;
}

// The reader exactly as a LIBERO recipe configures it. RobomimicReaderRegistration().create is
// what CreateReader("robomimic", ...) calls; used directly so the bench needs only lastcot_hdf5.
Result<std::unique_ptr<EpisodeReader>> LiberoReader() {
  const nlohmann::json options = {
      {"cameras", {{"agentview", "obs/agentview_rgb"}, {"wrist", "obs/eye_in_hand_rgb"}}},
      {"state", {"obs/ee_pos", "obs/ee_ori", "obs/gripper_states"}},
      {"image_rotation", "rot180"}};
  return RobomimicReaderRegistration().create(options);
}

int Measure(const Flags& flags) {
  std::unique_ptr<EpisodeReader> reader;
  if (flags.mode == "episodes") {
    Result<std::unique_ptr<EpisodeReader>> r = LiberoReader();
    if (!r.ok()) {
      std::fprintf(stderr, "robomimic reader: %s\n", r.status().ToString().c_str());
      return 1;
    }
    reader = std::move(*r);
  } else if (flags.mode != "arrays") {
    std::fprintf(stderr, "--mode must be arrays or episodes, got '%s'\n", flags.mode.c_str());
    return 2;
  }
  if (Status s = WarmPageCache(flags.file); !s.ok()) {
    std::fprintf(stderr, "%s\n", s.ToString().c_str());
    return 1;
  }
  std::vector<double> seconds;
  std::vector<double> cpu_seconds;
  std::vector<int64_t> faults;
  Measurement m;
  for (int r = 0; r < flags.repeats; ++r) {
    const int64_t faults0 = MinorFaults();
    const double cpu0 = CpuSeconds();
    const auto t0 = std::chrono::steady_clock::now();
    Result<Measurement> got = flags.mode == "arrays"
                                  ? ReadArrays(flags.file)
                                  : ReadEpisodes(*reader, flags.file, flags.threads);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!got.ok()) {
      std::fprintf(stderr, "%s\n", got.status().ToString().c_str());
      return 1;
    }
    m = *got;
    seconds.push_back(s);
    faults.push_back(MinorFaults() - faults0);
    cpu_seconds.push_back(CpuSeconds() - cpu0);
  }
  const size_t best = std::min_element(seconds.begin(), seconds.end()) - seconds.begin();
  std::vector<double> sorted = seconds;
  std::sort(sorted.begin(), sorted.end());
  const double median_s = sorted[sorted.size() / 2];
  nlohmann::json j = {{"impl", "lastcot"},
                      {"mode", flags.mode},
                      {"threads", flags.mode == "arrays" ? 1 : flags.threads},
                      {"demos", m.demos},
                      {"steps", m.steps},
                      {"repeats", flags.repeats},
                      {"seconds", seconds[best]},
                      {"steps_per_s", m.steps / seconds[best]},
                      {"median_steps_per_s", m.steps / median_s},
                      {"all_seconds", seconds},
                      {"all_cpu_seconds", cpu_seconds},
                      {"minor_faults", faults[best]},
                      {"all_minor_faults", faults},
                      {"peak_rss_mib", RuMaxRssMiB()},
                      {"vm_hwm_mib", VmHwmMiB()},
                      {"file_bytes", std::filesystem::file_size(flags.file)}};
  if (flags.mode == "episodes") j["png_bytes"] = m.png_bytes;
  std::printf("%s\n", j.dump().c_str());
  return 0;
}

int Usage() {
  std::fprintf(stderr,
               "usage: bench_hdf5_ingest --write FILE [--demos 50] [--steps 300] [--size 128]\n"
               "       bench_hdf5_ingest --mode arrays|episodes FILE [--threads N] [--repeats 3]\n");
  return 2;
}

int Main(int argc, char** argv) {
  Flags flags;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const bool has_value = i + 1 < argc;
    auto int_value = [&](int& out) {
      out = std::atoi(argv[++i]);
      return out > 0;
    };
    if (a == "--write" && has_value) {
      flags.write_path = argv[++i];
    } else if (a == "--mode" && i + 2 < argc) {
      flags.mode = argv[++i];
      flags.file = argv[++i];
    } else if (a == "--demos" && has_value) {
      if (!int_value(flags.demos)) return Usage();
    } else if (a == "--steps" && has_value) {
      if (!int_value(flags.steps)) return Usage();
    } else if (a == "--size" && has_value) {
      if (!int_value(flags.size)) return Usage();
    } else if (a == "--threads" && has_value) {
      if (!int_value(flags.threads)) return Usage();
    } else if (a == "--repeats" && has_value) {
      if (!int_value(flags.repeats)) return Usage();
    } else {
      return Usage();
    }
  }
  if (!flags.write_path.empty()) {
    if (Status s = WriteFile(flags); !s.ok()) {
      std::fprintf(stderr, "%s\n", s.ToString().c_str());
      return 1;
    }
    return 0;
  }
  if (flags.mode.empty()) return Usage();
  return Measure(flags);
}

}  // namespace
}  // namespace lastcot

int main(int argc, char** argv) { return lastcot::Main(argc, argv); }
