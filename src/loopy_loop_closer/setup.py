from setuptools import find_packages, setup

package_name = 'loopy_loop_closer'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    package_data={package_name: ['data/*.npz']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Loopy developers',
    maintainer_email='dev@loopy.invalid',
    description='Loopy loop closer: bag-of-words place recognition, submap registration, robust pose graph optimization.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'loop_closer_node = loopy_loop_closer.loop_closer_node:main',
            'loopy-train-vocabulary = loopy_loop_closer.train_vocabulary:main',
        ],
    },
)
