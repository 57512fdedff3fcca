// The OpenCV calls of the classical baseline behind a C interface (src/classical/opencv_ffi.rs
// declares it): SIFT with the ratio test, the robust essential matrix, recoverPose. Built by
// build.rs with the `classical` feature. Every function catches OpenCV's exceptions and
// returns 0 on success, or -1 with the exception's message in `err` (NUL-terminated).

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include <cstdint>
#include <cstring>
#include <exception>
#include <vector>

namespace {

void write_error(char* err, size_t err_len, const char* what) {
    if (err == nullptr || err_len == 0) return;
    std::strncpy(err, what, err_len - 1);
    err[err_len - 1] = '\0';
}

template <typename F>
int guarded(char* err, size_t err_len, F&& body) {
    try {
        body();
        return 0;
    } catch (const cv::Exception& e) {
        write_error(err, err_len, e.what());
    } catch (const std::exception& e) {
        write_error(err, err_len, e.what());
    } catch (...) {
        write_error(err, err_len, "an unknown C++ exception");
    }
    return -1;
}

// SIFT with OpenCV's defaults (3 layers per octave, contrast 0.04, edge 10, sigma 1.6).
void sift(const cv::Mat& image, std::vector<cv::KeyPoint>& keypoints, cv::Mat& descriptors) {
    cv::Ptr<cv::SIFT> detector = cv::SIFT::create(0, 3, 0.04, 10.0, 1.6);
    detector->detectAndCompute(image, cv::noArray(), keypoints, descriptors, false);
}

std::vector<cv::Point2d> points(const double* xy, size_t n) {
    std::vector<cv::Point2d> out(n);
    for (size_t i = 0; i < n; ++i) out[i] = cv::Point2d(xy[2 * i], xy[2 * i + 1]);
    return out;
}

}  // namespace

extern "C" {

// The ratio-test matches between two 8-bit gray images, as point pairs; free with
// rmn_matches_free.
struct rmn_matches {
    std::vector<double> first;   // x, y of each match in image 1
    std::vector<double> second;  // x, y in image 2
};

// An 8-bit gray image, row-major, read only.
struct rmn_image {
    const uint8_t* pixels;
    int width;
    int height;
};

// n point pairs, x and y interleaved: first[2i..2i+2] <-> second[2i..2i+2].
struct rmn_points {
    const double* first;
    const double* second;
    size_t n;
};

// findEssentialMat's robust estimator and its settings.
struct rmn_robust {
    int method;
    double probability;
    double threshold;
    int max_iters;
};

// Where findEssentialMat's results go: up to `capacity` row-major 3x3 candidates, their count,
// the estimator's inlier mask (n bytes).
struct rmn_essentials {
    double* essentials;
    size_t capacity;
    size_t* count;
    uint8_t* mask;
};

// Where recoverPose's results go: R row-major (9), t (3), how many matches were in front.
struct rmn_pose {
    double* rotation;
    double* translation;
    int* good;
};

int rmn_set_rng_seed(int seed, char* err, size_t err_len) {
    return guarded(err, err_len, [&] { cv::setRNGSeed(seed); });
}

int rmn_sift_ratio_matches(const rmn_image* image1, const rmn_image* image2, double ratio, rmn_matches** out,
                           char* err, size_t err_len) {
    *out = nullptr;
    return guarded(err, err_len, [&] {
        // The pixels are only read: wrapping them needs no copy.
        cv::Mat m1(image1->height, image1->width, CV_8UC1, const_cast<uint8_t*>(image1->pixels));
        cv::Mat m2(image2->height, image2->width, CV_8UC1, const_cast<uint8_t*>(image2->pixels));
        std::vector<cv::KeyPoint> k1, k2;
        cv::Mat d1, d2;
        sift(m1, k1, d1);
        sift(m2, k2, d2);
        auto* matches = new rmn_matches();
        *out = matches;
        if (k1.size() < 2 || k2.size() < 2) return;
        cv::BFMatcher matcher(cv::NORM_L2, false);
        std::vector<std::vector<cv::DMatch>> knn;
        matcher.knnMatch(d1, d2, knn, 2);
        for (const auto& pair : knn) {
            if (pair.size() < 2) continue;
            if (static_cast<double>(pair[0].distance) < ratio * static_cast<double>(pair[1].distance)) {
                const cv::Point2f a = k1[pair[0].queryIdx].pt, b = k2[pair[0].trainIdx].pt;
                matches->first.insert(matches->first.end(), {static_cast<double>(a.x), static_cast<double>(a.y)});
                matches->second.insert(matches->second.end(), {static_cast<double>(b.x), static_cast<double>(b.y)});
            }
        }
    });
}

size_t rmn_matches_len(const rmn_matches* m) { return m->first.size() / 2; }

const double* rmn_matches_first(const rmn_matches* m) { return m->first.data(); }

const double* rmn_matches_second(const rmn_matches* m) { return m->second.data(); }

void rmn_matches_free(rmn_matches* m) { delete m; }

// findEssentialMat over the point pairs and the row-major intrinsics, into `out`.
int rmn_find_essential(const rmn_points* pts, const double* intrinsics, const rmn_robust* robust,
                       const rmn_essentials* out, char* err, size_t err_len) {
    const size_t n = pts->n, capacity = out->capacity;
    double* essentials = out->essentials;
    size_t* count = out->count;
    uint8_t* mask = out->mask;
    *count = 0;
    return guarded(err, err_len, [&] {
        cv::Mat k(3, 3, CV_64F, const_cast<double*>(intrinsics));
        cv::Mat robust_mask;
        cv::Mat e = cv::findEssentialMat(points(pts->first, n), points(pts->second, n), k, robust->method,
                                         robust->probability, robust->threshold, robust->max_iters, robust_mask);
        const size_t found = e.empty() ? 0 : static_cast<size_t>(e.rows / 3);
        *count = found < capacity ? found : capacity;
        for (size_t i = 0; i < *count; ++i)
            for (int r = 0; r < 3; ++r)
                for (int c = 0; c < 3; ++c) essentials[9 * i + 3 * r + c] = e.at<double>(static_cast<int>(3 * i) + r, c);
        // No mask from the estimator means every match counts (recoverPose's reading of none).
        std::memset(mask, robust_mask.empty() ? 1 : 0, n);
        for (size_t i = 0; i < n && i < robust_mask.total(); ++i) mask[i] = robust_mask.ptr<uint8_t>()[i];
    });
}

// recoverPose for one row-major essential matrix, over the matches `mask` marks (n bytes,
// updated to the matches in front of both cameras): R row-major, t, and how many were in front.
int rmn_recover_pose(const double* essential, const rmn_points* pts, const double* intrinsics, uint8_t* mask,
                     const rmn_pose* out, char* err, size_t err_len) {
    const size_t n = pts->n;
    *out->good = 0;
    return guarded(err, err_len, [&] {
        cv::Mat e(3, 3, CV_64F, const_cast<double*>(essential));
        cv::Mat k(3, 3, CV_64F, const_cast<double*>(intrinsics));
        cv::Mat inliers(static_cast<int>(n), 1, CV_8U, mask);
        cv::Mat r, t;
        *out->good = cv::recoverPose(e, points(pts->first, n), points(pts->second, n), k, r, t, inliers);
        for (int i = 0; i < 3; ++i) {
            for (int j = 0; j < 3; ++j) out->rotation[3 * i + j] = r.at<double>(i, j);
            out->translation[i] = t.at<double>(i, 0);
        }
    });
}

}  // extern "C"
